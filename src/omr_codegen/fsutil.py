"""Output directories the tool shares with its user: it owns only the files it wrote.

:func:`publish` puts a finished set of files (rendered first into a scratch
directory) into an output directory:

- **Ownership.** The files the tool wrote are listed in the manifest
  ``.omr-manifest.json`` inside the output directory, each with its SHA-256 and the
  stage (``generate``, ``compile``, ``fmu``, ``report``, ``simulate``) that wrote it.
  A file the tool did not write, or one edited since it wrote it, is never
  overwritten or deleted: where an output's path is taken by such a file,
  :class:`OwnershipError` names it and the ``--force`` flag that overwrites it.
- **Atomic files.** Each file is first written to a temporary (``.omr-tmp-PID-N``)
  in the output directory itself (a subdirectory that is a mount point of another
  file system gets its own), flushed to disk, then renamed over its target; the manifest
  is written the same way, twice: before the renames it claims every file old and
  new (with both contents' digests), after them it lists exactly what is there. An
  interrupted run (Ctrl-C, SIGTERM, ``kill -9``, a full disk) leaves every file old or
  new, never partial, and every file it may have written claimed.
- **One writer.** The output directory is locked (``flock`` on the directory) for
  the whole publication; a concurrent run refuses cleanly with :class:`BusyError`.
  Temporaries whose process is dead are removed by the next run (a live run's, in
  a nested output directory under another lock, are left alone). Only the
  directories the outputs and the manifest name are looked at, never the rest of
  the tree: a file the tool reads (its manifest, a file it wrote) must be a regular
  file, and a FIFO, device or socket in its place is refused, never opened to block.
- **Pruning, per stage.** A stage whose product is a whole tree (``generate``,
  ``compile``, ``fmu``, ``report``) removes the files *it* wrote before and no longer
  produces, if unchanged since and never through a symbolic link; files of other
  stages sharing the directory are kept. ``simulate`` only adds.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import itertools
import json
import os
import re
import shutil
import signal
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any, Callable, Mapping

from omr_codegen.errors import ConfigError

__all__ = ["MANIFEST", "BusyError", "NotRegularFile", "OwnershipError", "Published", "check_outputs", "publish",
           "owned_files", "output_dir", "read_regular", "scratch_directory"]

#: The ownership manifest, inside every output directory the tool writes.
MANIFEST = ".omr-manifest.json"

#: Marker in the names of temporary siblings (never a user's file name by accident).
TMP_MARK = ".omr-tmp-"

#: A temporary sibling's name: ``.omr-tmp-PID-N`` (0.1 put the target's name first).
_TMP_NAME = re.compile(r"^\.(?:.*\.)?omr-tmp-(\d+)-\d+$")

#: The manifest of omr_codegen 0.1's generated tree: honoured as a claim of ownership.
LEGACY_MANIFEST = "manifest.json"

#: The manifest layout this version writes.
MANIFEST_SCHEMA = 2

#: Prefix of the scratch directories (``<tmp>/omr-STAGE-PID-XXXX``).
SCRATCH_PREFIX = "omr-"


class OwnershipError(ConfigError):
    """An output's path is taken by a file the tool did not write (or one edited since)."""

    def __init__(self, path: Path, flag: str = "--force", edited: bool = False, reason: str = ""):
        self.path, self.flag, self.edited = path, flag, edited
        self.reason = reason or ("was edited since omr-codegen wrote it" if edited else
                                 "was not written by omr-codegen")
        super().__init__(str(path), "<not written by omr-codegen>", f"a path the tool owns; pass {flag} to overwrite it")

    def line(self) -> str:
        return (f"{self.path}: this file {self.reason}; refusing to overwrite it (pass {self.flag} to overwrite it "
                "anyway)")


class BusyError(ConfigError):
    """Another run holds the output directory's lock."""

    def __init__(self, root: Path, option: str):
        super().__init__(option, str(root), "a directory no other omr-codegen run is writing to right now "
                         "(another run holds its lock; try again when it has finished)")


@dataclass(frozen=True)
class Owned:
    """A manifest entry: the digests the file may have (one; two while a run commits)
    and the stage that wrote it. An entry without a digest (a damaged manifest)
    matches nothing: such a file is treated as edited, never replaced or pruned."""

    hashes: tuple[str, ...]
    stage: str

    def matches(self, digest: str) -> bool:
        return digest in self.hashes


@dataclass(frozen=True)
class Published:
    """What :func:`publish` wrote: the root, the files (relative, sorted), the manifest."""

    root: Path
    files: tuple[str, ...]
    manifest: dict[str, Any]


def output_dir(path: str | Path | None, default: str | Path, option: str = "--out") -> Path:
    """The output directory a user named with ``option`` (``default`` when not given).

    Raises :class:`ConfigError` for an empty name, one that names an existing
    non-directory or a dangling symbolic link: a typo must never silently mean the
    default or replace a file.
    """
    if path is None:
        return Path(default)
    if str(path) == "":
        raise ConfigError(option, "", "a directory name (leave the option out for the default)")
    p = Path(path)
    if p.is_symlink() and not p.exists():
        raise ConfigError(option, str(p), "a directory; it is a symbolic link to nothing (dangling or a loop)")
    if p.exists() and not p.is_dir():
        raise ConfigError(option, str(p), "a directory; it names an existing file")
    return p


class NotRegularFile(OSError):
    """A path the tool would read (its manifest, a file it wrote) is a FIFO, a device
    or a socket: reading it could block forever or have effects, so it is never read."""


def _open_regular(path: Path):
    """``path`` opened for reading as a binary file object, only if it is a regular
    file (a symbolic link to one is followed). A FIFO, device or socket raises
    :class:`NotRegularFile` without blocking: it is stat-ed first, opened
    non-blocking, and checked again on the open descriptor."""
    def refuse() -> NotRegularFile:
        return NotRegularFile(errno.EINVAL, "not a regular file (a FIFO, device or socket)", str(path))

    if not stat.S_ISREG(os.stat(path).st_mode):
        raise refuse()
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    if not stat.S_ISREG(os.fstat(fd).st_mode):  # swapped between the two
        os.close(fd)
        raise refuse()
    os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def read_regular(path: Path) -> bytes:
    """The bytes of the regular file ``path``; :class:`NotRegularFile` (an ``OSError``)
    for anything else, without blocking on a FIFO."""
    with _open_regular(path) as fh:
        return fh.read()


def _sha256(path: Path) -> str:
    """The SHA-256 of the regular file ``path`` (:class:`NotRegularFile` otherwise)."""
    h = hashlib.sha256()
    with _open_regular(path) as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _safe_name(name: str) -> bool:
    """A manifest entry the tool may act on: a plain, normalized relative path inside
    the directory (no ``..``, ``.``, empty parts or absolute path), not the manifest."""
    rel = PurePosixPath(name)
    return (bool(name) and not rel.is_absolute() and str(rel) == name and ".." not in rel.parts
            and "." not in rel.parts and name != MANIFEST and TMP_MARK not in name and "\x00" not in name)


def _digests(value: Any) -> tuple[str, ...]:
    """The digests of a manifest entry's ``sha256`` (a string or a list of them)."""
    values = [value] if isinstance(value, str) else value if isinstance(value, list) else []
    return tuple(v for v in values if isinstance(v, str) and re.fullmatch(r"[0-9a-f]{64}", v))


def _read_manifest(root: Path) -> tuple[dict[str, Any] | None, bool]:
    """The parsed manifest (None if absent) and whether a file of that name exists
    that is not one of ours (then it is the user's file, not a manifest)."""
    path = root / MANIFEST
    if not (path.exists() or path.is_symlink()):
        return None, False
    try:
        data = json.loads(read_regular(path).decode("utf-8"))
    except (OSError, ValueError):
        return None, True
    ours = isinstance(data, dict) and str(data.get("generator", "")).startswith(("omr-codegen", "omr_codegen")) \
        and isinstance(data.get("files"), dict)
    return (data, False) if ours else (None, True)


def owned_files(root: Path) -> dict[str, Owned]:
    """The files the tool owns under ``root``, by relative path.

    Entries that are not plain relative paths inside ``root`` (a damaged or hostile
    manifest naming ``../x`` or ``/etc/x``) are ignored: the tool never acts outside
    the directory."""
    data, _ = _read_manifest(root)
    out: dict[str, Owned] = {}
    if data is not None:
        for name, entry in data["files"].items():
            if not isinstance(name, str) or not _safe_name(name):
                continue
            if isinstance(entry, dict):
                out[name] = Owned(_digests(entry.get("sha256")), str(entry.get("stage", "")))
            else:  # an earlier layout: name -> sha256
                out[name] = Owned(_digests(entry), "")
        return out
    try:
        legacy = json.loads(read_regular(root / LEGACY_MANIFEST).decode("utf-8"))
        if str(legacy.get("generator", "")).startswith("omr_codegen") and isinstance(legacy.get("files"), dict):
            # 0.1 recorded every file's SHA-256: an edit since is recognised as one
            out = {k: Owned(_digests(v) or ("0" * 64,), "generate") for k, v in legacy["files"].items()
                   if isinstance(k, str) and _safe_name(k)}
            out[LEGACY_MANIFEST] = Owned((_sha256(root / LEGACY_MANIFEST),), "generate")
    except (OSError, ValueError, AttributeError):
        pass
    return out


def stage_record(root: Path, stage: str) -> dict[str, Any] | None:
    """What ``stage`` recorded about its last run into ``root`` (its ``about``), or None."""
    data, _ = _read_manifest(root)
    if data is None or not isinstance(data.get("stages"), dict):
        return None
    record = data["stages"].get(stage)
    return record if isinstance(record, dict) else None


class _Lock:
    """An exclusive, non-blocking ``flock`` on a directory, held while in the ``with``."""

    def __init__(self, root: Path, option: str):
        self.root, self.option, self.fd = root, option, -1

    def __enter__(self) -> "_Lock":
        self.fd = os.open(self.root, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(self.fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise BusyError(self.root, self.option) from None
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        os.close(self.fd)  # releases the lock


#: Temporaries this process is writing right now (its own leftovers are the rest).
_LIVE: set[Path] = set()

#: Serial numbers of temporaries, for the whole process (a name is never reused).
_SERIAL = itertools.count(1)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def _remove_dead_temporaries(directory: Path) -> None:
    """Remove temporaries of dead runs in ``directory``; a live run's are left alone
    (it may be publishing into a nested output directory under its own lock)."""
    try:
        entries = list(directory.iterdir())
    except OSError:
        return
    for entry in entries:
        match = _TMP_NAME.match(entry.name)
        if not match or not entry.is_file() or entry.is_symlink():
            continue
        pid = int(match.group(1))
        dead = entry not in _LIVE if pid == os.getpid() else not _alive(pid)
        if dead:
            try:
                entry.unlink(missing_ok=True)
            except OSError:  # a read-only disk: the run's own write will say so, naming its output
                pass


def _write_atomic(target: Path, data: bytes, serial: list[int], mode: int = 0o644, where: Path | None = None) -> Path:
    """Write ``data`` to a fresh temporary in ``where`` (default: beside ``target``; a
    directory on its file system, so the temporary can be renamed over it); returns
    its path. On failure the temporary is removed and the error names ``target``.
    (``serial`` counts this publication's temporaries; names come from a
    process-wide counter.)"""
    serial[0] += 1
    tmp = (target.parent if where is None else where) / f"{TMP_MARK}{os.getpid()}-{next(_SERIAL)}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, mode)
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    _LIVE.add(tmp)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        _LIVE.discard(tmp)
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        _LIVE.discard(tmp)
        raise
    return tmp


def _manifest_bytes(manifest: Mapping[str, Any]) -> bytes:
    return (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def _entry(digests: list[str], stage: str) -> dict[str, Any]:
    unique = list(dict.fromkeys(d for d in digests if d))
    return {"sha256": unique[0] if len(unique) == 1 else unique, "stage": stage}


def _no_symlink_between(root: Path, target: Path) -> bool:
    """True when no directory between ``root`` and ``target`` is a symbolic link."""
    here = target.parent
    while here != root:
        if here.is_symlink():
            return False
        here = here.parent
    return True


def _check_targets(root: Path, names: list[str], stage: str, force: bool,
                   option: str) -> tuple[dict[str, Any] | None, dict[str, Owned], dict[str, str]]:
    """The checks :func:`publish` makes before it writes anything into the existing
    directory ``root``: the manifest is the tool's (or ``force``), and no output's path is
    taken by a file the tool did not write, one edited since, one another stage wrote,
    a link, a FIFO, device or socket, or a directory; no parent is a link or a file.
    Returns the manifest (or None), the owned files and the digests of the outputs'
    present contents; raises :class:`OwnershipError` or :class:`ConfigError`."""
    data, foreign_manifest = _read_manifest(root)
    manifest_path = root / MANIFEST
    if manifest_path.is_symlink() or manifest_path.exists() and not manifest_path.is_file():
        raise ConfigError(option, str(manifest_path), "the tool's manifest file; it is a directory, a link, or a "
                          "FIFO, device or socket")
    if foreign_manifest and not force:
        raise OwnershipError(root / MANIFEST, reason="is not a manifest omr-codegen can read (yours, or damaged)")
    previous = owned_files(root)
    targets = {name: root / name for name in names}
    old_digest: dict[str, str] = {}
    for name, target in targets.items():
        for parent in reversed(Path(name).parents[:-1]):
            p = root / parent
            if p.is_symlink():
                raise ConfigError(option, str(p), "a real directory inside the output directory; it is a "
                                  "symbolic link, and the tool writes nowhere else")
            if p.exists() and not p.is_dir():
                raise ConfigError(option, str(p), "a directory for the tool's files; it is a file")
        if target.is_dir() and not target.is_symlink():
            raise ConfigError(option, str(target), "a file path the tool can write; it is a directory")
        if not (target.is_symlink() or target.exists()) or force:
            continue
        owner = previous.get(name)
        if owner is None:
            raise OwnershipError(target)
        if target.is_symlink():
            raise OwnershipError(target, reason="was replaced by a symbolic link")
        try:
            old_digest[name] = _sha256(target)
        except NotRegularFile:
            raise OwnershipError(target, reason="was replaced by a FIFO, device or socket") from None
        if not owner.matches(old_digest[name]):
            raise OwnershipError(target, edited=True)
        if owner.stage and owner.stage != stage:
            raise OwnershipError(target, reason=f"was written by `omr-codegen {owner.stage}`, not {stage}")
    return data, previous, old_digest


def check_outputs(names: list[str] | tuple[str, ...], out_dir: str | Path, *, stage: str, force: bool = False,
                  option: str = "--out") -> None:
    """Refuse, before any work, what :func:`publish` of the files ``names`` into
    ``out_dir`` by ``stage`` would refuse at the end (the same rules, no lock, nothing
    written): a verb that runs for minutes checks its outputs first, so a user's file
    in the way costs nothing. Raises :class:`OwnershipError` or :class:`ConfigError`."""
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ConfigError(option, str(root), "a directory; it names an existing file")
    for name in names:
        if not _safe_name(name):
            raise ConfigError(option, name, "outputs with plain relative names")
    if root.is_dir():
        _check_targets(root, sorted(names), stage, force, option)


def publish(files: Mapping[str, Path | bytes | str], out_dir: str | Path, *, stage: str, force: bool = False,
            prune: bool = True, about: Mapping[str, Any] | Callable[[dict[str, Any] | None], Mapping[str, Any]] | None = None,
            option: str = "--out") -> Published:
    """Put ``files`` (relative path -> source file, bytes or text) into ``out_dir``.

    ``stage`` names the verb writing (its files are pruned only by itself);
    ``force`` lets the tool overwrite files it does not own or that were edited;
    ``prune`` removes the files this stage owned and no longer produces; ``about``
    is recorded in the manifest under the stage (the generator, the inputs' digest,
    the certificate), or is a function of the stage's previous record (None if
    none) returning the new one, called under the lock (a stage that adds files,
    ``simulate``, keeps its record of each; the function may refuse by raising).
    ``option`` is the CLI flag that named ``out_dir``. A source
    file's permission bits are kept (an executable stays executable). Returns a
    :class:`Published` record. Raises :class:`OwnershipError`, :class:`BusyError`
    or :class:`ConfigError` before anything in ``out_dir`` changed, and ``OSError``
    (naming the output file) if writing fails, leaving every file old or new.
    """
    from omr_codegen import __version__

    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ConfigError(option, str(root), "a directory; it names an existing file")
    names = sorted(files)
    for name in names:
        if not _safe_name(name):
            raise ConfigError(option, name, "outputs with plain relative names (this one is reserved or not "
                              f"normalized: {MANIFEST} and names holding {TMP_MARK!r} belong to the tool)")
    root.mkdir(parents=True, exist_ok=True)
    with _Lock(root, option):
        data, previous, old_digest = _check_targets(root, names, stage, force, option)
        targets = {name: root / name for name in names}
        for name, target in targets.items():
            if force and target.is_file() and not target.is_symlink():
                old_digest[name] = _sha256(target)
        stale = [n for n, o in previous.items() if n not in files and o.stage == stage] if prune else []
        old_stages = dict(data.get("stages", {})) if data and isinstance(data.get("stages"), dict) else {}
        record = about(old_stages.get(stage) if isinstance(old_stages.get(stage), dict) else None) \
            if callable(about) else about
        new_stages = {**old_stages, stage: dict(record or {})}
        head = {"generator": f"omr-codegen {__version__}", "schema": MANIFEST_SCHEMA}
        kept = {n: o for n, o in previous.items() if n not in files and n not in stale}
        # Only what the outputs and the manifest name is looked at, never the rest of the
        # tree (a --out holding /usr or a link to /proc/1/cwd): this run's temporaries are
        # all written in the output directory itself (below), so a run killed at any
        # moment leaves them there; a directory the outputs or the manifest name is
        # swept for those of older versions, which wrote them beside their targets.
        sweep = {root} | {d for d in {t.parent for t in targets.values()} | {(root / n).parent for n in previous}
                          if _no_symlink_between(root, d / "x")}
        temporaries: dict[str, Path] = {}
        claim_tmp = final_tmp = None
        serial = [0]

        def discard_temporaries() -> None:
            for tmp in [*temporaries.values(), claim_tmp, final_tmp]:
                if tmp is not None:
                    try:
                        tmp.unlink(missing_ok=True)
                    except OSError:
                        pass
                    _LIVE.discard(tmp)

        try:
            for directory in sorted({t.parent for t in targets.values()}):
                directory.mkdir(parents=True, exist_ok=True)
            home = {d: root if d == root or os.stat(d).st_dev == os.stat(root).st_dev else d
                    for d in {t.parent for t in targets.values()}}  # a mount point inside keeps its own
            for directory in sorted(sweep):
                _remove_dead_temporaries(directory)
            hashes: dict[str, str] = {}
            for name, target in targets.items():
                src = files[name]
                mode = 0o644
                if isinstance(src, Path):
                    mode = src.stat().st_mode & 0o777
                    payload = src.read_bytes()
                else:
                    payload = src.encode() if isinstance(src, str) else src
                hashes[name] = hashlib.sha256(payload).hexdigest()
                temporaries[name] = _write_atomic(target, payload, serial, mode, home[target.parent])
            as_kept = {n: _entry(list(o.hashes), o.stage) for n, o in kept.items()}
            # The claim keeps the stages' old records: until the final manifest is in
            # place, nothing reads this run's record (a --fmus check after a kill -9
            # mid-commit sees the old build, and the files' two digests, and refuses).
            claim = {**head, "stages": old_stages,
                     "files": {**as_kept,
                               **{n: _entry(list(o.hashes), o.stage) for n, o in previous.items() if n in stale},
                               **{n: _entry([old_digest.get(n, ""), h], stage) for n, h in hashes.items()}}}
            manifest = {**head, "stages": new_stages,
                        "files": {**as_kept, **{n: _entry([h], stage) for n, h in hashes.items()}}}
            claim_tmp = _write_atomic(root / MANIFEST, _manifest_bytes(claim), serial)
            final_tmp = _write_atomic(root / MANIFEST, _manifest_bytes(manifest), serial)
        except BaseException:
            discard_temporaries()
            raise
        # The commit: no SIGINT/SIGTERM may land inside it (kill -9 still leaves every
        # file old or new, and claimed by the manifest written first).
        blocked = {signal.SIGINT, signal.SIGTERM}
        previous_mask = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
        try:
            os.replace(claim_tmp, root / MANIFEST)
            for name in names:
                os.replace(temporaries[name], targets[name])
            for name in stale:
                target = root / name
                if (target.is_file() and not target.is_symlink() and _no_symlink_between(root, target)
                        and _unchanged(previous[name], target)):
                    target.unlink()
                    _remove_empty_parents(target.parent, root)
            os.replace(final_tmp, root / MANIFEST)
            _fsync_directory(root)
        except BaseException:
            discard_temporaries()  # those not renamed yet; every file is still old or new
            raise
        finally:
            _LIVE.difference_update([*temporaries.values(), claim_tmp, final_tmp])
            signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)
    return Published(root.resolve(), tuple(names), manifest)


def _unchanged(owner: Owned, path: Path) -> bool:
    """Is ``path`` still the file ``owner`` records (False for anything unreadable)?"""
    try:
        return owner.matches(_sha256(path))
    except OSError:
        return False


def _remove_empty_parents(directory: Path, root: Path) -> None:
    while directory != root and root in directory.parents:
        try:
            directory.rmdir()
        except OSError:
            return
        directory = directory.parent


def _fsync_directory(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def read_tree(root: Path) -> dict[str, Path]:
    """Every file under ``root`` (a scratch directory), relative path -> path."""
    return {str(p.relative_to(root)): p for p in sorted(root.rglob("*"))
            if p.is_file() and p.name != SCRATCH_MARK}


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8, LF line ends) into a scratch tree, creating parents."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)


#: The verbs that make scratch directories.
SCRATCH_STAGES = ("generate", "compile", "fmu", "report", "simulate", "study")

#: Every kind of private temporary directory (:func:`make_scratch`): the verbs' scratch
#: directories, an FMU instance's extraction (``fmu``, as the verb), a study
#: worker's FMU files (``study-fmus``) and the native master's build (``master``).
SCRATCH_KINDS = (*SCRATCH_STAGES, "study-fmus", "master", "sensitivity")

#: The marker file inside every scratch directory: only a directory holding it is ever
#: removed as a dead run's leftover (never a user's directory that looks alike).
SCRATCH_MARK = ".omr-scratch"


_SCRATCH_NAME = re.compile(rf"^{SCRATCH_PREFIX}(?:{'|'.join(SCRATCH_KINDS)})-(\d+)-[a-z0-9_]{{8}}$")


def _host() -> str:
    return os.uname().nodename


def make_scratch(kind: str) -> Path:
    """A new private directory ``<tmp>/omr-KIND-PID-XXXXXXXX`` (``kind`` one of
    :data:`SCRATCH_KINDS`) holding the marker file :data:`SCRATCH_MARK`; the caller
    removes it. If the process dies first (``kill -9``), :func:`reap_dead_scratch`
    removes it on a later run. Raises ``OSError`` naming ``$TMPDIR`` where none can be
    made."""
    if kind not in SCRATCH_KINDS:
        raise ValueError(kind)
    base = Path(tempfile.gettempdir())
    try:
        path = Path(tempfile.mkdtemp(prefix=f"{SCRATCH_PREFIX}{kind}-{os.getpid()}-"))
        (path / SCRATCH_MARK).write_text(_host())
    except OSError as exc:
        raise OSError(exc.errno, exc.strerror, f"{base} (the scratch directory, $TMPDIR)") from None
    return path


def reap_dead_scratch() -> None:
    """Remove every private directory of :func:`make_scratch` whose process is dead:
    by the PID in its name, holding the marker file written on this machine (never a
    user's directory that looks alike, nor a live process's)."""
    try:
        for entry in Path(tempfile.gettempdir()).iterdir():
            match = _SCRATCH_NAME.match(entry.name)
            if not match or _alive(int(match.group(1))) or entry.is_symlink() or not entry.is_dir():
                continue
            try:
                if read_regular(entry / SCRATCH_MARK).decode("utf-8", "replace") == _host():
                    shutil.rmtree(entry, ignore_errors=True)
            except OSError:
                continue
    except OSError:
        pass


class scratch_directory:
    """A private scratch directory ``<tmp>/omr-STAGE-PID-XXXXXXXX``, removed on exit.

    ``kill -9`` skips the removal; so on entry, scratch directories of dead processes
    (by the PID in their name, holding this tool's marker file, on this machine) are
    removed first, and they never pile up. An OSError without a file name inside
    (a full ``$TMPDIR``) is re-raised naming the scratch directory.
    """

    def __init__(self, stage: str):
        if stage not in SCRATCH_STAGES:
            raise ValueError(stage)
        self.stage = stage
        self.path: Path | None = None

    def __enter__(self) -> str:
        reap_dead_scratch()
        self.path = make_scratch(self.stage)
        return str(self.path)

    def __exit__(self, kind, exc, tb) -> None:
        if self.path is not None:
            shutil.rmtree(self.path, ignore_errors=True)
        if isinstance(exc, OSError) and exc.filename is None:
            raise OSError(exc.errno, exc.strerror, f"{self.path} (the scratch directory, $TMPDIR)") from None
