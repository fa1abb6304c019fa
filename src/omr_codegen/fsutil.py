"""Output directories the tool shares with its user: it owns only the files it wrote.

:func:`publish` puts a finished set of files (rendered first into a scratch
directory) into an output directory:

- **Ownership.** The files the tool wrote are listed, with their SHA-256, in the
  manifest ``.omr-manifest.json`` inside the output directory. A file it does not
  own is never deleted or overwritten: where an output's path is taken by such a
  file, :class:`OwnershipError` names it and the ``--force`` flag that overwrites it.
- **Atomic files.** Each file is first written to a temporary sibling
  (``.NAME.omr-tmp-PID-N``), flushed to disk, then renamed over its target; the
  manifest is written the same way, twice: before the renames it claims every file
  old and new, after them it lists exactly what is there. An interrupted run
  (Ctrl-C, SIGTERM, ``kill -9``, a full disk) leaves every file old or new, never
  partial, and every file it may have written claimed.
- **One writer.** The output directory is locked (``flock`` on the directory) for
  the whole publication; a concurrent run refuses cleanly with :class:`BusyError`.
  Under the lock, any ``.omr-tmp-`` sibling is a dead run's leftover and is removed.
- **Pruning.** A stage whose product is the whole tree (``generate``, ``fmu``,
  ``report``) removes the files it owned and no longer produces; one that adds to a
  directory (``simulate``) keeps them.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from omr_codegen.errors import ConfigError

__all__ = ["MANIFEST", "BusyError", "OwnershipError", "Published", "publish", "owned_files", "output_dir"]

#: The ownership manifest, inside every output directory the tool writes.
MANIFEST = ".omr-manifest.json"

#: Marker in the names of temporary siblings (never a user's file name by accident).
TMP_MARK = ".omr-tmp-"

#: The manifest of omr_codegen 0.1's generated tree: honoured as a claim of ownership.
LEGACY_MANIFEST = "manifest.json"


class OwnershipError(ConfigError):
    """An output's path is taken by a file the tool did not write."""

    def __init__(self, path: Path, flag: str = "--force"):
        self.path, self.flag = path, flag
        super().__init__(str(path), "<not written by omr-codegen>", f"a path the tool owns; pass {flag} to overwrite it")

    def line(self) -> str:
        return f"{self.path}: this file was not written by omr-codegen; refusing to overwrite it (pass {self.flag} to)"


class BusyError(ConfigError):
    """Another run holds the output directory's lock."""

    def __init__(self, root: Path, option: str):
        super().__init__(option, str(root), "a directory no other omr-codegen run is writing to right now "
                         "(another run holds its lock; try again when it has finished)")


@dataclass(frozen=True)
class Published:
    """What :func:`publish` wrote: the root, the files (relative, sorted), the manifest."""

    root: Path
    files: tuple[str, ...]
    manifest: dict[str, Any]


def output_dir(path: str | Path | None, default: str | Path, option: str = "--out") -> Path:
    """The output directory a user named with ``option`` (``default`` when not given).

    Raises :class:`ConfigError` for an empty name, or one that names an existing
    non-directory: a typo must never silently mean the default or replace a file.
    """
    if path is None:
        return Path(default)
    if str(path) == "":
        raise ConfigError(option, "", "a directory name (leave the option out for the default)")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(option, str(p), "a directory; it names an existing file")
    return p


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _safe_name(name: str) -> bool:
    """A manifest entry the tool may act on: a plain relative path inside the directory."""
    rel = Path(name)
    return (bool(name) and not rel.is_absolute() and ".." not in rel.parts and name != MANIFEST
            and TMP_MARK not in name and "\x00" not in name)


def owned_files(root: Path) -> dict[str, str]:
    """The files the tool owns under ``root``: relative path -> SHA-256 (or '' unknown).

    Entries that are not plain relative paths inside ``root`` (a damaged or hostile
    manifest naming ``../x`` or ``/etc/x``) are ignored: the tool never acts outside
    the directory."""
    return {k: v for k, v in _read_manifest(root).items() if _safe_name(k)}


def _read_manifest(root: Path) -> dict[str, str]:
    manifest = root / MANIFEST
    try:
        data = json.loads(manifest.read_text("utf-8"))
        files = data.get("files", {})
        if isinstance(files, dict) and all(isinstance(k, str) for k in files):
            return {k: str(v) for k, v in files.items()}
    except FileNotFoundError:
        pass
    except (OSError, ValueError, AttributeError):
        return {}
    legacy = root / LEGACY_MANIFEST
    try:
        data = json.loads(legacy.read_text("utf-8"))
        if str(data.get("generator", "")).startswith("omr_codegen") and isinstance(data.get("files"), dict):
            return {**{k: "" for k in data["files"]}, LEGACY_MANIFEST: ""}
    except (OSError, ValueError, AttributeError):
        pass
    return {}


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


def _remove_stale_temporaries(directory: Path) -> None:
    """Remove dead runs' temporary siblings in ``directory`` (call with the lock held)."""
    try:
        entries = list(directory.iterdir())
    except (FileNotFoundError, NotADirectoryError):
        return
    for entry in entries:
        if TMP_MARK in entry.name and entry.name.startswith(".") and entry.is_file():
            entry.unlink(missing_ok=True)


def _write_atomic(target: Path, data: bytes, serial: list[int]) -> Path:
    """Write ``data`` to a fresh temporary sibling of ``target``; returns its path."""
    serial[0] += 1
    tmp = target.parent / f".{target.name}{TMP_MARK}{os.getpid()}-{serial[0]}"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)
    return tmp


def _manifest_bytes(manifest: Mapping[str, Any]) -> bytes:
    return (json.dumps(manifest, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()


def publish(files: Mapping[str, Path | bytes | str], out_dir: str | Path, *, force: bool = False,
            prune: bool = True, about: Mapping[str, Any] | None = None, option: str = "--out") -> Published:
    """Put ``files`` (relative path -> source file, bytes or text) into ``out_dir``.

    ``force`` lets the tool overwrite files it does not own; ``prune`` removes the
    files it owned and no longer produces; ``about`` is recorded in the manifest
    (the generator, the inputs' digest, the certificate). ``option`` is the CLI flag
    that named ``out_dir``, for messages. Returns a :class:`Published` record.
    Raises :class:`OwnershipError`, :class:`BusyError` or :class:`ConfigError`
    before anything in ``out_dir`` changed.
    """
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise ConfigError(option, str(root), "a directory; it names an existing file")
    names = sorted(files)
    for name in names:
        rel = Path(name)
        if not _safe_name(name):
            raise ValueError(f"not a relative output path: {name}")
    root.mkdir(parents=True, exist_ok=True)
    with _Lock(root, option):
        previous = owned_files(root)
        targets = {name: root / name for name in names}
        for name, target in targets.items():
            for parent in reversed(Path(name).parents[:-1]):
                p = root / parent
                if p.exists() and not p.is_dir():
                    raise ConfigError(option, str(p), "a directory for the tool's files; it is a file")
            if target.is_dir():
                raise ConfigError(option, str(target), "a file path the tool can write; it is a directory")
            if (target.exists() or target.is_symlink()) and name not in previous and not force:
                raise OwnershipError(target)
        stale = [n for n in previous if n not in files] if prune else []
        directories = {root} | {t.parent for t in targets.values()}
        temporaries: dict[str, Path] = {}
        claim_tmp = final_tmp = None
        serial = [0]
        try:
            for directory in sorted(directories):
                directory.mkdir(parents=True, exist_ok=True)
                _remove_stale_temporaries(directory)
            for name, target in targets.items():
                src = files[name]
                data = src.encode() if isinstance(src, str) else src if isinstance(src, bytes) else src.read_bytes()
                temporaries[name] = _write_atomic(target, data, serial)
            hashes = {name: hashlib.sha256(temporaries[name].read_bytes()).hexdigest() for name in names}
            kept = {} if prune else {n: h for n, h in previous.items() if n not in files}
            manifest = {**(about or {}), "files": {**kept, **hashes}}
            claim = {**(about or {}), "files": {**previous, **hashes}}
            claim_tmp = _write_atomic(root / MANIFEST, _manifest_bytes(claim), serial)
            final_tmp = _write_atomic(root / MANIFEST, _manifest_bytes(manifest), serial)
        except BaseException:
            for tmp in [*temporaries.values(), claim_tmp, final_tmp]:
                if tmp is not None:
                    tmp.unlink(missing_ok=True)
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
                if target.is_file() and (previous[name] in ("", _sha256(target))):
                    target.unlink()
                    _remove_empty_parents(target.parent, root)
            os.replace(final_tmp, root / MANIFEST)
            _fsync_directory(root)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous_mask)
    return Published(root.resolve(), tuple(names), manifest)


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
    return {str(p.relative_to(root)): p for p in sorted(root.rglob("*")) if p.is_file()}


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8, LF line ends) into a scratch tree, creating parents."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
