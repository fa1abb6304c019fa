"""The cache of the expensive products: the derived model, the certificate, the designed
controller, the lowered numbers a run's checks need, the generated C and the built FMUs.

It is content-addressed: an entry's key is the SHA-256 of what it is a product of (the
robot and controller specs as :meth:`~omr_codegen.spec.RobotSpec.as_dict` gives them,
whatever else shapes it, such as the precision or a scenario's digest), of the whole
installed package (:func:`source_digest`: every file under the package directory,
its code, templates and data, found by walking it rather than from a list), and of
the versions of Python, SymPy, CasADi and the other libraries whose output enters a
product (NumPy, SciPy, python-flint, Jinja2, FMPy, Matplotlib). A changed input, a
changed line of the tool or another SymPy is another key: nothing stale is ever found.

Where it lives: ``OMR_CODEGEN_CACHE`` when set, else the user's cache directory
(:func:`platformdirs.user_cache_dir`, ``~/.cache/omr-codegen`` on Linux). It is the one
place outside ``--out`` that the tool writes; ``--no-cache`` bypasses it (nothing is
read or written there), and ``omr-codegen cache info`` / ``cache clear`` manage it.

- **Entries** are directories ``entries/<k[:2]>/<k>/`` holding the product's files and
  ``entry.json``, which lists each file's size and SHA-256. An entry is filled in a
  private temporary directory beside them and renamed into place in one step, so a
  reader sees a whole entry or none; two processes filling one key both build, and the
  second rename loses harmlessly (the first entry stays, it is the same product).
- **Reads are verified**: every file is hashed against ``entry.json`` as it is read. A
  damaged entry (a file changed, truncated or missing, an unreadable ``entry.json``)
  is removed and rebuilt, with one warning line.
- **Size is bounded** (:data:`DEFAULT_LIMIT`, 1 GiB; ``OMR_CODEGEN_CACHE_SIZE`` in bytes,
  or with a K, M or G suffix): after each new entry the least recently used ones
  (a hit touches its ``entry.json``) are removed until the total fits.

Objects (the model, certificates) are pickled; a cache directory is the user's own,
as trusted as the package's installation, and the digest check guards against
damage, not against someone who can write there.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import pickle
import re
import shutil
import sys
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping

from omr_codegen import __version__
from omr_codegen.errors import ConfigError
from omr_codegen.fsutil import _alive

__all__ = ["BYPASS_ENV", "CACHE_ENV", "DEFAULT_LIMIT", "LIMIT_ENV", "CacheInfo", "cache_root", "clear", "compiler_identity",
           "enabled", "entry_key",
           "files", "info", "memo", "size_limit", "source_digest", "use"]

#: The environment variable that moves the cache (a directory; created when needed).
CACHE_ENV = "OMR_CODEGEN_CACHE"

#: The environment variable that bounds its size (bytes, or with a K, M or G suffix).
LIMIT_ENV = "OMR_CODEGEN_CACHE_SIZE"

#: The default bound: 1 GiB (a robot's products, FMUs with win64 binaries included,
#: take a few MB).
DEFAULT_LIMIT = 1 << 30

#: The layout's version: a cache of another layout is ignored, never misread.
LAYOUT = "v1"

_ENTRY = "entry.json"
_state = {"enabled": True, "warn": None}


def _default_warn(line: str) -> None:
    print(f"omr-codegen: warning: {line}", file=sys.stderr)


#: Set (to 1) while the cache is bypassed, so that the processes a run starts (a study's
#: Dask workers) bypass it too.
BYPASS_ENV = "OMR_CODEGEN_NO_CACHE"


@contextlib.contextmanager
def use(enabled: bool = True, warn: Callable[[str], None] | None = None) -> Iterator[None]:
    """Within the block, read and fill the cache (``enabled``) or bypass it (in the
    processes started meanwhile too, through ``OMR_CODEGEN_NO_CACHE``); ``warn`` prints a
    damaged entry's warning line (default: to stderr)."""
    before, bypass = dict(_state), os.environ.get(BYPASS_ENV)
    _state.update(enabled=enabled, warn=warn)
    if not enabled:
        os.environ[BYPASS_ENV] = "1"
    try:
        yield
    finally:
        _state.clear()
        _state.update(before)
        if bypass is None:
            os.environ.pop(BYPASS_ENV, None)
        else:
            os.environ[BYPASS_ENV] = bypass


def enabled() -> bool:
    """Whether the products are read from and written to the cache (not ``--no-cache``,
    in this process or the one that started it)."""
    return bool(_state["enabled"]) and not os.environ.get(BYPASS_ENV)


def cache_root() -> Path:
    """The cache directory: ``$OMR_CODEGEN_CACHE``, else the user's cache directory for
    omr-codegen (platformdirs). Raises :class:`ConfigError` for an empty variable."""
    given = os.environ.get(CACHE_ENV)
    if given is not None:
        if not given.strip():
            raise ConfigError(CACHE_ENV, given, "a directory for the cache (unset it for the user's cache directory)")
        return Path(given)
    import platformdirs

    return Path(platformdirs.user_cache_dir("omr-codegen", appauthor=False))


def size_limit() -> int:
    """The bound on the cache's size in bytes: ``$OMR_CODEGEN_CACHE_SIZE`` (a whole number,
    optionally with K, M or G: powers of 1024), else :data:`DEFAULT_LIMIT`."""
    text = os.environ.get(LIMIT_ENV)
    if text is None:
        return DEFAULT_LIMIT
    match = re.fullmatch(r"\s*([0-9]{1,15})\s*([KMG]?)i?B?\s*", text, re.IGNORECASE)
    if not match:
        raise ConfigError(LIMIT_ENV, text, "a size in bytes, such as 500M, 2G or 1000000")
    return int(match.group(1)) << {"": 0, "K": 10, "M": 20, "G": 30}[match.group(2).upper()]


@lru_cache(maxsize=1)
def source_digest() -> str:
    """SHA-256 over every file of the installed package (relative name and bytes, in
    sorted order; ``__pycache__`` left out), and over the templates directory when
    ``OMR_CODEGEN_TEMPLATES`` puts it elsewhere: the code that makes every product."""
    package = Path(__file__).resolve().parent
    roots = [package]
    templates = os.environ.get("OMR_CODEGEN_TEMPLATES")
    if templates and not Path(templates).resolve().is_relative_to(package):
        roots.append(Path(templates).resolve())
    h = hashlib.sha256()
    for root in roots:
        for path in sorted(p for p in root.rglob("*") if "__pycache__" not in p.parts and p.is_file()):
            h.update(str(path.relative_to(root)).encode() + b"\0")
            h.update(hashlib.sha256(path.read_bytes()).digest())
        h.update(b"\1")
    return h.hexdigest()


@lru_cache(maxsize=1)
def _versions() -> dict[str, str]:
    from importlib.metadata import version

    # SymPy and CasADi shape the model and the C; the others what is computed or drawn from
    # them (the closed loop's numbers, the interval proofs, the templates, FMPy's FMI
    # headers, the figures): another version of any is another key
    names = ("sympy", "casadi", "numpy", "scipy", "python-flint", "jinja2", "fmpy", "matplotlib")
    return {"omr_codegen": __version__, "python": sys.version.split()[0], **{n: version(n) for n in names}}


@lru_cache(maxsize=None)
def compiler_identity(command: str) -> tuple[str, str]:
    """A C compiler as a key part: its resolved path and the first line of its
    ``--version`` ("" if it cannot run): another compiler is another key."""
    import subprocess

    path = shutil.which(command) or command
    try:
        proc = subprocess.run([path, "--version"], capture_output=True, text=True)
    except OSError:
        return path, ""
    return path, proc.stdout.splitlines()[0] if proc.returncode == 0 and proc.stdout else ""


def entry_key(kind: str, parts: Mapping[str, Any]) -> str:
    """The key of the ``kind`` product of ``parts`` (JSON values: specs as dicts,
    digests, flags), the package's source and the library versions: a SHA-256."""
    blob = json.dumps({"kind": kind, "parts": parts, "source": source_digest(), "versions": _versions(),
                       "layout": LAYOUT}, sort_keys=True, allow_nan=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()


def _entries(root: Path) -> Path:
    return root / LAYOUT / "entries"


def _entry_dir(root: Path, key: str) -> Path:
    return _entries(root) / key[:2] / key


class _Damaged(Exception):
    """An entry whose files do not match its ``entry.json`` (the message says how)."""


def _read_entry(directory: Path) -> dict[str, bytes] | None:
    """The files of the entry in ``directory``, each checked against its SHA-256; None
    when there is no entry. Raises :class:`_Damaged` for a damaged one."""
    try:
        meta_bytes = (directory / _ENTRY).read_bytes()
    except FileNotFoundError:
        if directory.exists():
            raise _Damaged(f"{_ENTRY} is missing") from None
        return None
    try:
        meta = json.loads(meta_bytes)
        listed = meta["files"]
        assert isinstance(listed, dict)
    except (ValueError, KeyError, AssertionError, TypeError):
        raise _Damaged(f"{_ENTRY} is unreadable") from None
    out = {}
    for name, digest in listed.items():
        try:
            data = (directory / name).read_bytes()
        except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
            if not (directory / _ENTRY).exists():
                return None  # evicted by another run while being read: a miss
            raise _Damaged(f"{name} is missing") from None
        if hashlib.sha256(data).hexdigest() != digest:
            raise _Damaged(f"{name}'s SHA-256 differs from {_ENTRY}'s")
        out[name] = data
    with contextlib.suppress(OSError):
        os.utime(directory / _ENTRY)  # least recently used: a hit is a use
    return out


def _discard(root: Path, directory: Path) -> None:
    """Remove an entry: renamed away first (atomic), then deleted (a cache that cannot
    be written keeps it: the next read finds it damaged again)."""
    try:
        trash = Path(tempfile.mkdtemp(prefix="discard-", dir=_tmp(root)))
    except OSError:
        return
    with contextlib.suppress(OSError):
        os.rename(directory, trash / "entry")
    shutil.rmtree(trash, ignore_errors=True)


def _tmp(root: Path) -> Path:
    tmp = root / LAYOUT / "tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    return tmp


def _write_entry(root: Path, key: str, kind: str, payload: Mapping[str, bytes]) -> None:
    """Fill the entry ``key`` with ``payload`` ({relative name: bytes}) atomically: into
    a private temporary directory, then renamed into place (another process's entry
    of the same key, already there, is kept)."""
    target = _entry_dir(root, key)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f"fill-{os.getpid()}-", dir=_tmp(root)))
    try:
        for name, data in payload.items():
            path = staging / name
            path.parent.mkdir(parents=True, exist_ok=True)
            with open(path, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        meta = {"kind": kind, "generator": f"omr_codegen {__version__}",
                "files": {name: hashlib.sha256(data).hexdigest() for name, data in sorted(payload.items())},
                "size": sum(len(d) for d in payload.values())}
        with open(staging / _ENTRY, "w") as f:
            json.dump(meta, f, indent=1, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        try:
            os.rename(staging, target)
        except OSError:
            if not target.is_dir():  # not the race lost to another filler: a real failure
                raise
            return
        staging = None
    finally:
        if staging is not None:
            shutil.rmtree(staging, ignore_errors=True)
    _evict(root, keep=target)


def _get(kind: str, parts: Mapping[str, Any], build: Callable[[], dict[str, bytes]]) -> dict[str, bytes]:
    """The files of the ``kind`` product of ``parts``: from the cache (verified), or
    ``build()`` and stored. With the cache bypassed, just ``build()``."""
    if not enabled():
        return build()
    root = cache_root()
    key = entry_key(kind, parts)
    directory = _entry_dir(root, key)
    try:
        found = _read_entry(directory)
    except _Damaged as damage:
        (_state["warn"] or _default_warn)(f"the cache entry {directory} ({kind}) is damaged ({damage}): rebuilt")
        _discard(root, directory)
        found = None
    except OSError:  # unreadable (permissions, a vanished file mid-read): build afresh
        found = None
    if found is not None:
        return found
    payload = build()
    try:
        _write_entry(root, key, kind, payload)
    except OSError as exc:  # a full or read-only cache costs speed, never a result
        (_state["warn"] or _default_warn)(f"the cache {root} could not store a {kind} entry: "
                                          f"{exc.strerror or exc}")
    return payload


def memo(kind: str, parts: Mapping[str, Any], build: Callable[[], Any]) -> Any:
    """The object ``build()`` makes for ``parts`` (pickled in the cache: made once, then
    loaded). See :func:`entry_key` for what the key covers."""
    made: list[Any] = []

    def payload() -> dict[str, bytes]:
        made.append(build())
        return {"value.pickle": pickle.dumps(made[0], protocol=pickle.HIGHEST_PROTOCOL)}

    data = _get(kind, parts, payload)
    return made[0] if made else pickle.loads(data["value.pickle"])


def files(kind: str, parts: Mapping[str, Any], out: Path, build: Callable[[], Any],
          names: list[str] | None = None) -> tuple[str, ...]:
    """The files ``build()`` writes under the directory ``out`` for ``parts`` (all of
    them, or the relative ``names``): on a hit they are written there from the cache
    instead (the same bytes) and ``build`` is not called. Returns their names relative
    to ``out``, sorted."""
    built: list[bool] = []

    def payload() -> dict[str, bytes]:
        build()
        built.append(True)
        if names is not None:
            return {name: (out / name).read_bytes() for name in names}
        return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}

    data = _get(kind, parts, payload)
    if not built:
        for name, blob in data.items():
            path = out / name
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(blob)
    return tuple(sorted(data))


@contextlib.contextmanager
def _locked(root: Path) -> Iterator[None]:
    (root / LAYOUT).mkdir(parents=True, exist_ok=True)
    with open(root / LAYOUT / "lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        yield


@dataclass(frozen=True)
class CacheInfo:
    """What :func:`info` finds: the directory, its entries by kind (count, bytes), the
    total size and the bound."""

    root: Path
    kinds: dict[str, tuple[int, int]]
    total: int
    limit: int

    @property
    def count(self) -> int:
        return sum(n for n, _ in self.kinds.values())


def _scan(root: Path) -> list[tuple[float, int, str, Path]]:
    """Every entry as (last use, size in bytes, kind, directory)."""
    out = []
    base = _entries(root)
    if not base.is_dir():
        return out
    for shard in base.iterdir():
        if not shard.is_dir():
            continue
        for entry in shard.iterdir():
            try:
                stat = (entry / _ENTRY).stat()
                meta = json.loads((entry / _ENTRY).read_bytes())
                size, kind = int(meta["size"]) + stat.st_size, str(meta["kind"])
            except (OSError, ValueError, KeyError, TypeError):
                stat, size, kind = entry.stat(), 0, "damaged"
            out.append((stat.st_mtime, size, kind, entry))
    return out


def _evict(root: Path, keep: Path) -> None:
    """Remove the least recently used entries (never ``keep``) until the cache fits
    :func:`size_limit`."""
    limit = size_limit()
    with _locked(root):
        _remove_dead_fills(root)
        entries = sorted(_scan(root))
        total = sum(size for _, size, _, _ in entries)
        for _, size, _, directory in entries:
            if total <= limit:
                break
            if directory == keep:
                continue
            _discard(root, directory)
            total -= size


def _remove_dead_fills(root: Path) -> None:
    """Remove the temporaries of runs that died filling an entry (named by their PID)."""
    for path in _tmp(root).iterdir():
        match = re.fullmatch(r"fill-([0-9]+)-.*", path.name)
        if match and not _alive(int(match.group(1))):
            shutil.rmtree(path, ignore_errors=True)


def info() -> CacheInfo:
    """The cache's directory, entries by kind, total size and bound."""
    root = cache_root()
    kinds: dict[str, tuple[int, int]] = {}
    entries = _scan(root)
    for _, size, kind, _ in entries:
        n, b = kinds.get(kind, (0, 0))
        kinds[kind] = (n + 1, b + size)
    return CacheInfo(root, dict(sorted(kinds.items())), sum(e[1] for e in entries), size_limit())


def clear() -> int:
    """Remove every entry (and every temporary a dead run left); returns how many
    entries there were. Only the cache's own layout directory is removed, never
    anything else in the cache directory."""
    root = cache_root()
    layout = root / LAYOUT
    if not layout.is_dir():
        return 0
    with _locked(root):
        count = len(_scan(root))
        for sub in ("entries", "tmp"):
            if (layout / sub).exists():
                trash = Path(tempfile.mkdtemp(prefix="clear-", dir=root / LAYOUT))
                os.rename(layout / sub, trash / sub)
                shutil.rmtree(trash, ignore_errors=True)
    return count
