"""The docs: comments cite docs/paper-decisions.md by section number (every cited section
exists, and nothing cites notes that live outside the repository); the generated reference
pages match the code they are generated from; the README is short and its links resolve,
and so do the links between the docs pages."""

from __future__ import annotations

import argparse
import importlib.util
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "paper-decisions.md"
CITING = [*sorted((ROOT / "src").rglob("*")), *sorted((ROOT / "tests").rglob("*.py")),
          *sorted((ROOT / "benchmarks").rglob("*.py")), ROOT / "README.md",
          *sorted(p for p in (ROOT / "docs").rglob("*.md") if p.name != "paper-decisions.md")]


def _texts():
    for path in CITING:
        if path.is_file() and path.suffix in {".py", ".toml", ".jinja", ".c", ".h", ".md"}:
            yield path, path.read_text("utf-8")


def test_every_cited_section_exists():
    sections = {int(n) for n in re.findall(r"^## (\d+)\. ", DOC.read_text("utf-8"), re.M)}
    cited = {}
    for path, text in _texts():
        for m in re.finditer(r"paper-decisions\.md,? sections? (\d+)(?:\s*(?:-|and|,)\s*(\d+))*", text):
            for n in re.findall(r"\d+", m.group(0)):
                cited.setdefault(int(n), []).append(path.relative_to(ROOT).as_posix())
    assert cited, "the code cites the decisions page somewhere"
    missing = {n: where for n, where in cited.items() if n not in sections}
    assert not missing, f"cited sections that docs/paper-decisions.md does not have: {missing}"


def test_nothing_cites_notes_outside_the_repository():
    this = Path(__file__).resolve()
    bad = [f"{path.relative_to(ROOT)}:{i}" for path, text in _texts() if path.resolve() != this
           for i, line in enumerate(text.splitlines(), 1) if re.search(r"READING\.md|\.\./shared|shared/paper", line)]
    assert not bad, bad


# --------------------------------------------------------------------------- #
# The generated reference pages
# --------------------------------------------------------------------------- #


def gen_reference():
    """docs/gen_reference.py, imported as a module."""
    spec = importlib.util.spec_from_file_location("gen_reference", ROOT / "docs" / "gen_reference.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("gen_reference", module)
    spec.loader.exec_module(module)
    return module


def test_every_reference_page_matches_its_code():
    """The CLI, FMU-variable, file-format and C API pages (and the shipped schemas) are what
    docs/gen_reference.py makes from the code now: a verb, an option, a variable, a key or a
    header changed without its page fails here."""
    stale = gen_reference().stale()
    assert not stale, f"out of date with the code: {stale}; run `make reference`"


def test_a_cli_option_added_without_its_page_is_caught(monkeypatch):
    """The negative case: an option added to a verb changes the CLI page, so the checked-in
    page no longer matches."""
    import omr_codegen.cli as cli

    gen = gen_reference()
    original = cli.build_parser

    def with_an_extra_option() -> argparse.ArgumentParser:
        parser = original()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        sub.choices["simulate"].add_argument("--undocumented", help="an option nobody documented")
        return parser

    monkeypatch.setattr(cli, "build_parser", with_an_extra_option)
    page = gen.cli_page()
    assert "--undocumented" in page
    assert page != (ROOT / "docs" / "reference" / "cli.md").read_text("utf-8")
    assert "docs/reference/cli.md" in gen.stale()


def test_the_cli_page_documents_every_verb_and_option():
    """Read the other way: every verb and every option string of the parser appears on the page."""
    from omr_codegen.cli import build_parser

    page = (ROOT / "docs" / "reference" / "cli.md").read_text("utf-8")
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name, verb in sub.choices.items():
        assert f"## {name}\n" in page, name
        for action in verb._actions:
            if isinstance(action, argparse._HelpAction):  # -h, --help: every verb's, said once on the page
                continue
            for option in action.option_strings:
                assert f"`{option}" in page or f"/ {option}" in page, (name, option)


def test_the_exit_statuses_page_lists_every_error_status():
    import omr_codegen.errors as errors

    page = (ROOT / "docs" / "exit-statuses.md").read_text("utf-8")
    listed = {int(n) for n in re.findall(r"^\| (\d+) \|", page, re.M)}
    statuses = {cls.exit_status for cls in vars(errors).values()
                if isinstance(cls, type) and issubclass(cls, errors.OmrError)}
    assert statuses | {0, 130, 141} <= listed, f"missing from docs/exit-statuses.md: {statuses - listed}"


# --------------------------------------------------------------------------- #
# The README and the links between pages
# --------------------------------------------------------------------------- #


def slug(heading: str) -> str:
    """The anchor MkDocs' toc extension gives a heading (its default slugify)."""
    text = re.sub(r"[`*_]", "", heading).strip().lower()
    text = re.sub(r"[^\w\s-]", "", text)
    return re.sub(r"[-\s]+", "-", text).strip("-")


def anchors(path: Path) -> set[str]:
    text, fence = [], False
    for line in path.read_text("utf-8").splitlines():
        if line.startswith("```"):
            fence = not fence
        elif not fence and re.match(r"#{1,6} ", line):
            text.append(slug(line.lstrip("#")))
    return set(text)


def broken_links(page: Path) -> list[str]:
    """The relative links of the Markdown ``page`` (outside code) whose file or anchor is missing."""
    body = re.sub(r"```.*?```", "", page.read_text("utf-8"), flags=re.S)
    body = re.sub(r"`[^`]*`", "", body)
    bad = []
    for target in re.findall(r"\]\(([^)\s]+)\)", body):
        if re.match(r"[a-z]+:", target):
            continue
        file, _, anchor = target.partition("#")
        path = (page.parent / file).resolve() if file else page
        if not path.is_file():
            bad.append(f"{target} (no such file)")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            bad.append(f"{target} (no such heading)")
    return bad


def test_the_readme_is_short_and_every_docs_link_in_it_resolves():
    readme = ROOT / "README.md"
    size = len(readme.read_bytes())
    assert size <= 10 * 1024, f"README.md is {size} bytes; the rest belongs on the docs pages"
    text = readme.read_text("utf-8")
    assert text.split("\n")[3:5] == ["make all     # set up .venv, install, run the whole pipeline on the paper's "
                                      "prototype robot",
                                      "make test    # run the tests (the developer tier, about 3 minutes on 2 "
                                      "cores; make test-all adds the slow tier)"], "the two commands open it"
    links = re.findall(r"\]\((docs/[^)\s]+)\)", text)
    assert len(links) >= 15, "the README links the docs pages"
    assert not broken_links(readme)


def test_every_link_between_docs_pages_resolves():
    pages = sorted((ROOT / "docs").rglob("*.md"))
    bad = {str(p.relative_to(ROOT)): b for p in pages if (b := broken_links(p))}
    assert not bad, bad


def test_a_broken_link_is_caught(tmp_path):
    page = tmp_path / "page.md"
    (tmp_path / "other.md").write_text("# Other\n\n## A section\n")
    page.write_text("[ok](other.md#a-section) [gone](missing.md) [no anchor](other.md#nothing) `[code](x.md)`\n")
    assert broken_links(page) == ["missing.md (no such file)", "other.md#nothing (no such heading)"]


def test_every_docs_page_is_in_the_site_nav():
    """MkDocs --strict refuses a page missing from the nav only as a warning it prints; the
    nav is checked here without MkDocs installed."""
    nav = re.findall(r":\s*([\w./-]+\.md)\s*$", (ROOT / "mkdocs.yml").read_text("utf-8"), re.M)
    pages = {p.relative_to(ROOT / "docs").as_posix() for p in (ROOT / "docs").rglob("*.md")}
    assert pages == set(nav), f"pages not in the nav: {pages - set(nav)}; nav entries with no page: {set(nav) - pages}"


@pytest.mark.skipif(importlib.util.find_spec("mkdocs") is None, reason="mkdocs is in the docs extra (make docs)")
@pytest.mark.slow
def test_the_site_builds_strictly(tmp_path):
    import subprocess

    built = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir",
                            str(tmp_path / "site")], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert built.returncode == 0, built.stderr
    assert (tmp_path / "site" / "reference" / "cli.html").is_file()
