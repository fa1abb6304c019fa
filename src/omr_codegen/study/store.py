"""The store: a study's output directory, its Parquet part files, and what resume keeps.

The output directory is shared by the rules of :mod:`omr_codegen.fsutil`. Finished
samples are streamed as Parquet part files ``parts/<digest16>-<seq>.parquet``
(:class:`ResultStore`); each part is one :func:`~omr_codegen.fsutil.publish` of its
own (temporary sibling, claim in the manifest, rename), so every part on disk is
complete and owned by the ``study`` verb; the set of parts is the one output that is
partial by design. ``parts/`` is locked for the whole run
(:func:`study_directory`: a second run into the same directory refuses).
:meth:`ResultStore.survey` sorts this study's parts into the intact ones, which
``--resume`` keeps, and the damaged or unowned ones, which only ``--resume --force``
deletes; :func:`check_outputs` refuses, before any sample runs, a final output
(:data:`FINAL_OUTPUTS`) that the final publication would refuse. Depends on
nothing else of the package.
"""

from __future__ import annotations

import contextlib
import re
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

from omr_codegen import __version__
from omr_codegen.errors import ConfigError

__all__ = ["DEFAULT_STUDY_DIR", "PARTS", "FINAL_OUTPUTS", "ResultStore", "study_directory", "check_outputs",
           "damaged_parts"]

#: Where `omr-codegen study` writes by default.
DEFAULT_STUDY_DIR = Path("study")

#: The folder of the part files, in the output directory.
PARTS = "parts"
_PART = re.compile(r"^([0-9a-f]{16})-(\d{6})\.parquet$")


class ResultStore:
    """The parts of one study in ``root/parts/``: each part one complete Parquet file,
    published on its own (claimed in the manifest before its rename)."""

    def __init__(self, root: Path, digest: str, columns: Sequence[str], param_columns: Sequence[str],
                 force: bool):
        self.root, self.digest, self.force = root, digest, force
        self.prefix = digest[:16]
        self.columns = list(columns)
        self.param_columns = list(param_columns)
        self.seq = 0

    def schema(self):
        import pyarrow as pa

        fields = [pa.field("sample", pa.int64())]
        fields += [pa.field(k, pa.string()) for k in ("run", "controller", "gain_set", "status", "message")]
        fields += [pa.field("saturation", pa.float64())]
        fields += [pa.field(c, pa.float64()) for c in self.param_columns + self.columns]
        return pa.schema(fields, metadata={"omr_study_sha256": self.digest, "generator": f"omr-codegen {__version__}"})

    def existing(self) -> tuple[list[Path], list[Path]]:
        """This study's parts, and the parts of other studies, under ``parts/``."""
        d = self.root / PARTS
        mine, others = [], []
        if d.is_dir() and not d.is_symlink():
            for p in sorted(d.iterdir()):
                m = _PART.match(p.name)
                if m:
                    (mine if m.group(1) == self.prefix else others).append(p)
        return mine, others

    def survey(self, paths: Iterable[Path]) -> tuple[dict[Path, Any], list[tuple[Path, str]]]:
        """This study's parts ``paths`` sorted into the intact ones (owned, unedited,
        readable, of this study: their Arrow tables, by path) and the others, each with
        what is wrong with it (damaged, edited, or not written by the ``study`` verb).
        Raises :class:`ConfigError` for a directory that has a part's name."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from omr_codegen.fsutil import _sha256, owned_files

        owned = owned_files(self.root)
        intact: dict[Path, Any] = {}
        damaged: list[tuple[Path, str]] = []
        for p in paths:
            self.seq = max(self.seq, int(_PART.match(p.name).group(2)) + 1)  # type: ignore[union-attr]
            if p.is_dir() and not p.is_symlink():
                raise ConfigError("--out", str(p), "a part file where a part's name is; it is a directory, which "
                                  "the tool never deletes (move it away)")
            entry = owned.get(f"{PARTS}/{p.name}")
            if p.is_symlink() or not p.is_file():
                damaged.append((p, "is a symbolic link or not a regular file"))
            elif entry is None:
                damaged.append((p, "is not in the manifest (omr-codegen did not write it)"))
            elif entry.stage != "study":
                damaged.append((p, f"was written by `omr-codegen {entry.stage or 'an unknown verb'}`, not study"))
            elif not entry.matches(_sha256(p)):
                damaged.append((p, "was changed since omr-codegen wrote it"))
            else:
                try:
                    table = pq.read_table(p)
                except (OSError, pa.ArrowException):
                    damaged.append((p, "is not a readable Parquet file"))
                    continue
                meta = table.schema.metadata or {}
                if meta.get(b"omr_study_sha256", b"").decode() != self.digest:
                    damaged.append((p, f"is not a part of this study (sha256 {self.digest[:12]})"))
                    continue
                try:
                    intact[p] = table.cast(self.schema())
                except (pa.ArrowException, ValueError, TypeError):
                    damaged.append((p, "does not have this study's columns"))
        return intact, damaged

    def load(self, tables: Mapping[Path, Any]):
        """The rows of the intact parts' ``tables`` (see :meth:`survey`) as one Arrow table."""
        import pyarrow as pa

        if not tables:
            return pa.Table.from_pylist([], schema=self.schema())
        return pa.concat_tables(list(tables.values()))

    def write(self, rows: list[dict]) -> Path:
        """Publish ``rows`` as the next part file; returns its path."""
        import io

        import pyarrow as pa
        import pyarrow.parquet as pq

        from omr_codegen.fsutil import publish

        table = pa.Table.from_pylist(rows, schema=self.schema())
        buf = io.BytesIO()
        pq.write_table(table, buf)
        name = f"{PARTS}/{self.prefix}-{self.seq:06d}.parquet"
        self.seq += 1
        publish({name: buf.getvalue()}, self.root, stage="study", force=self.force, prune=False,
                about={"generator": f"omr-codegen {__version__}", "study_sha256": self.digest, "complete": False})
        return self.root / name



@contextlib.contextmanager
def study_directory(root: Path) -> Iterator[None]:
    """Make ``root`` and ``root/parts/`` where missing and hold ``parts/``' lock while
    in the ``with``. On an exception (a refusal, a failure, Ctrl-C), every directory
    made here that is still empty is removed again, under the lock; nothing that was
    there before is. Raises :class:`ConfigError` (nothing made) for an ``--out``
    where no directory can be made, or whose ``parts`` is a file or a link."""
    from omr_codegen.fsutil import _Lock

    made = _make_directories(root)
    with _Lock(root / PARTS, "--out"):
        try:
            yield
        except BaseException:
            _remove_empty(made)
            raise


def _make_directories(root: Path) -> list[Path]:
    """Make ``root`` (and its missing parents) and ``root/parts/``; returns what was
    made, outermost first. Raises :class:`ConfigError` naming ``--out``, with nothing
    made, where that is not possible."""
    parts = root / PARTS
    missing = []
    here = root
    try:
        while not (here.exists() or here.is_symlink()) and here.parent != here:
            missing.append(here)
            here = here.parent
        if missing and not here.is_dir():
            kind = "a symbolic link to nothing" if here.is_symlink() and not here.exists() else "a file"
            raise ConfigError("--out", str(root), f"a directory the tool can make; {here} is {kind}, not a directory")
        if parts.is_symlink():
            raise ConfigError("--out", str(parts), "a real directory for the study's part files; it is a symbolic "
                              "link")
        if parts.exists() and not parts.is_dir():
            raise ConfigError("--out", str(parts), "a directory for the study's part files; a file of that name is "
                              "there, which the tool does not replace (move it away, or use another --out)")
        if not parts.exists():
            missing.insert(0, parts)
    except OSError as exc:  # a parent the tool may not look into
        raise ConfigError("--out", str(root), f"a directory the tool can make ({exc.strerror})") from None
    made: list[Path] = []
    for directory in reversed(missing):
        try:
            directory.mkdir()
        except OSError as exc:
            _remove_empty(made)
            raise ConfigError("--out", str(root), f"a directory the tool can make (making {directory}: "
                              f"{exc.strerror})") from None
        made.append(directory)
    return made


def _remove_empty(made: Sequence[Path]) -> None:
    """Remove the directories ``made`` (outermost first) that are empty, innermost first."""
    for directory in reversed(made):
        try:
            directory.rmdir()
        except OSError:  # not empty (kept), or gone
            pass


def damaged_parts(damaged: Sequence[tuple[Path, str]]) -> str:
    """What a refusal over this study's damaged or unowned parts expects, and the
    options that discard them."""
    (first, why), n = damaged[0], len(damaged)
    more = f", and {n - 1} more {'is' if n == 2 else 'are'} damaged or not its own" if n > 1 else ""
    return (f"a directory whose part files of this study are intact and omr-codegen's own ({PARTS}/{first.name} "
            f"{why}{more}); pass --resume --force to delete {'it' if n == 1 else 'them'} and rerun "
            f"{'its' if n == 1 else 'their'} samples")


#: The files a study publishes at its end besides its parts (figures only where they apply).
FINAL_OUTPUTS = ("results.parquet", "summary.md", "summary.json", "study.toml", "ecdf.png", "paired.png",
                 "ecdf_meas.png", "paired_meas.png", "sensitivity.png")


def check_outputs(root: Path, force: bool) -> None:
    """Refuse before any sample runs where the final publication would: a file among
    :data:`FINAL_OUTPUTS` that the tool did not write, that was edited since, or that
    another verb wrote (the same rules as :func:`omr_codegen.fsutil.publish`)."""
    from omr_codegen.fsutil import OwnershipError, _sha256, owned_files

    if force:
        return
    owned = owned_files(root)
    for name in FINAL_OUTPUTS:
        target = root / name
        if not (target.exists() or target.is_symlink()):
            continue
        entry = owned.get(name)
        if entry is None:
            raise OwnershipError(target)
        if target.is_symlink():
            raise OwnershipError(target, reason="was replaced by a symbolic link")
        if not entry.matches(_sha256(target)):
            raise OwnershipError(target, edited=True)
        if entry.stage and entry.stage != "study":
            raise OwnershipError(target, reason=f"was written by `omr-codegen {entry.stage}`, not study")

