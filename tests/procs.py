"""Processes a test starts, reaped even when the test run itself is killed.

:func:`popen` is ``subprocess.Popen`` whose child gets ``SIGKILL`` as soon as the
process that started it dies (Linux's ``PR_SET_PDEATHSIG``, set between fork and
exec), so a ``dask worker``, a ``dask scheduler`` or an ``omr-codegen study`` that a
test started does not outlive a ``kill -9`` of pytest. A LocalCluster's workers need
nothing: Dask ends them when the process holding the cluster dies. Call :func:`popen`
from the main thread: the kernel sends the signal when the starting *thread* ends.
"""

from __future__ import annotations

import ctypes
import signal
import subprocess
import sys
from typing import Any, Callable

#: prctl(2)'s option that sets the signal a child gets when its parent dies.
PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a forked child before exec: ask the kernel for SIGKILL when the parent dies."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")


def popen(argv: list[str], *, preexec_fn: Callable[[], Any] | None = None, **kwargs: Any) -> subprocess.Popen:
    """``subprocess.Popen(argv, **kwargs)``, the child killed when this process dies
    (also when it dies by ``kill -9``); ``preexec_fn`` runs after that is arranged."""
    if not sys.platform.startswith("linux"):
        return subprocess.Popen(argv, preexec_fn=preexec_fn, **kwargs)

    def prepare() -> None:
        die_with_parent()
        if preexec_fn is not None:
            preexec_fn()

    return subprocess.Popen(argv, preexec_fn=prepare, **kwargs)


def stop(procs: list[subprocess.Popen], grace: float = 10.0) -> None:
    """Terminate each of ``procs`` still running, then kill those that are not gone
    after ``grace`` seconds; waits for all (no zombie left)."""
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(grace)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
