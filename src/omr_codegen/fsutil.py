"""Write a whole output tree to a temporary sibling and move it into place at the end.

A failure (an exception, Ctrl-C, or SIGTERM turned into an exception by the CLI)
leaves the previous tree untouched and no partial files in its place.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def staged_directory(target: str | Path) -> Iterator[Path]:
    """Yield an empty temporary directory; on success it replaces ``target``.

    The temporary directory is a hidden sibling of ``target`` (same file system,
    so the final moves are renames). The old tree is renamed aside first and
    removed only after the new one is in place.
    """
    target = Path(target).resolve()
    target.parent.mkdir(parents=True, exist_ok=True)
    _recover(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
    tmp.chmod(0o755)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    backup = target.parent / f".{target.name}.old"
    # The swap is two renames; no SIGINT/SIGTERM may land between them.
    blocked = {signal.SIGINT, signal.SIGTERM}
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, blocked)
    try:
        if backup.exists():
            shutil.rmtree(backup)
        if target.exists():
            os.rename(target, backup)
        os.rename(tmp, target)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
    shutil.rmtree(backup, ignore_errors=True)


def _recover(target: Path) -> None:
    """Restore ``target`` from its backup if a previous run died between the renames."""
    backup = target.parent / f".{target.name}.old"
    if backup.exists() and not target.exists():
        os.rename(backup, target)


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8, LF line ends) creating parent directories."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(text)
