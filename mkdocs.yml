# The docs site: `make docs` builds it into site/ with --strict (every warning, a broken
# internal link or anchor included, fails the build), offline: no web fonts (font: false),
# no CDN, no plugin that fetches anything. use_directory_urls: false makes every link a
# file, so site/index.html works opened from the file system (search needs the pages
# served: python3 -m http.server -d site). Material's offline plugin is left out: it loads
# a shim from a CDN.
site_name: omr_codegen
site_description: From an omnidirectional robot's physics to a certified POFC controller in C and FMUs
docs_dir: docs
site_dir: site
strict: true
use_directory_urls: false
exclude_docs: |
  gen_reference.py
theme:
  name: material
  font: false
  features:
    - navigation.sections
    - content.code.copy
plugins:
  - search
markdown_extensions:
  - admonition
  - tables
  - toc:
      permalink: true
validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
nav:
  - Home: index.md
  - Tutorial: tutorial.md
  - Using it:
      - The command line: usage.md
      - Exit statuses: exit-statuses.md
      - Wheel layouts and gains: layouts.md
      - The certificate: certificate.md
      - The C controller: c-controller.md
      - Single precision and firmware: firmware.md
      - The FMUs: fmus.md
      - Co-simulation and the report: cosim.md
      - Robustness studies: studies.md
      - Identifying the robot from a log: identify.md
  - Reference:
      - File formats and schemas: files.md
      - Robot file: reference/robot.md
      - Controller file: reference/controller.md
      - Scenario file: reference/scenario.md
      - Study file: reference/study.md
      - CLI: reference/cli.md
      - C API: reference/c-api.md
      - FMU variables: reference/fmu-variables.md
  - Inside:
      - Architecture: architecture.md
      - Paper decisions: paper-decisions.md
      - What we test: testing.md
      - Measured: measured.md
      - The studies' results: studies/README.md
      - paper_circle: studies/paper_circle/summary.md
      - paper_lemniscate: studies/paper_lemniscate/summary.md
