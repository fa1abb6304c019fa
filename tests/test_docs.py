"""Comments cite docs/paper-decisions.md by section number: every cited section exists,
and nothing cites notes that live outside the repository."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "paper-decisions.md"
CITING = [*sorted((ROOT / "src").rglob("*")), *sorted((ROOT / "tests").rglob("*.py")),
          *sorted((ROOT / "benchmarks").rglob("*.py")), ROOT / "README.md"]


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
