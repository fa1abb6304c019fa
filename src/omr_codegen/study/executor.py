"""The executor: run a study's pending samples in this process or on Dask.

``workers = 0`` runs them here, one after another. Otherwise the samples go to Dask
in chunks (:func:`chunks`: about eight a thread, at most :data:`MAX_CHUNK` samples
each), one task per chunk, on a new :func:`local_cluster` or on the scheduler at an
address (``--scheduler``); the FMU bytes are one task result every worker fetches
once. A killed worker's chunks are rerun by Dask. :func:`execute` hands each
finished sample's rows to a callback in the order they finish; the results do not
depend on where they ran. Depends on :mod:`.spec`, :mod:`.design` and
:mod:`.worker`.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import threading
from typing import Callable, Sequence

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.study.design import sample_parameters
from omr_codegen.study.spec import StudySpec
from omr_codegen.study.worker import Job, fmu_blobs, run_sample, run_samples

__all__ = ["MAX_CHUNK", "CLUSTER_CONFIG", "SCHEDULER_TIMEOUT", "chunks", "local_cluster", "execute", "check_workers",
           "machine_cores", "scheduler_problem"]


#: Most samples in one Dask task (see :func:`chunks`).
MAX_CHUNK = 8

#: The Dask configuration of a :func:`local_cluster` (its workers get it too):
#:
#: - ``worker-saturation`` inf: a study submits all its chunks at once, each of about
#:   the same cost; without queuing the scheduler hands them all out, so a worker never
#:   waits a round trip for its next chunk (with Dask's default, 1.1 tasks a thread,
#:   each worker idles for milliseconds between tasks);
#: - no profiling: Dask samples the workers' threads' stacks every 10 ms for its
#:   dashboard, which a study does not open (7 % of a worker's CPU time here);
#: - the event loops' health tick every second (Dask's 20 ms only dates a blocked-loop
#:   warning), the system monitor (the dashboard's CPU and network figures) every 5 s
#:   and the memory monitor every second (Dask's 100 ms: a study's workers hold a few
#:   FMU instances): an idle local cluster of two workers took 10 % of a core with
#:   Dask's intervals and 2 % with these, CPU the workers' runs share with them on a
#:   machine with a core a worker.
#:
#: A scheduler and workers started by hand get the same from the environment (see
#: docs/studies.md).
CLUSTER_CONFIG = {"distributed.scheduler.worker-saturation": math.inf,
                  "distributed.worker.profile.enabled": False,
                  "distributed.admin.tick.interval": "1s",
                  "distributed.admin.system-monitor.interval": "5s",
                  "distributed.worker.memory.monitor-interval": "1s"}


def chunks(pending: Sequence[int], threads: int) -> list[list[int]]:
    """The ``pending`` samples in consecutive chunks, one Dask task each: about eight
    chunks for each of the cluster's ``threads``, at most :data:`MAX_CHUNK` samples a
    chunk. A task costs the scheduler and the client milliseconds of their own, which
    a 25-ms run would otherwise pay once per sample; eight chunks a thread still
    balance the load at the end, and a killed worker loses at most one chunk a thread
    (rerun by Dask). A sample's results do not depend on its chunk."""
    size = max(1, min(MAX_CHUNK, len(pending) // (8 * max(threads, 1))))
    return [list(pending[i:i + size]) for i in range(0, len(pending), size)]


def local_cluster(workers: int | None = None):
    """A Dask ``LocalCluster`` of ``workers`` processes (default: one per core,
    :func:`machine_cores`), one
    thread each, that hands every submitted chunk of samples out at once, its workers
    deaf to a terminal's Ctrl-C (the study handles it)."""
    import logging

    import dask
    from distributed import LocalCluster

    n = workers or machine_cores()
    with dask.config.set(CLUSTER_CONFIG), _workers_ignore_sigint():
        # silence_logs: the workers' own log lines (a heartbeat that fails while an
        # interrupted study closes its cluster) are not the user's business; what a
        # sample does wrong is in its row, what the study does wrong is the one line
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=logging.CRITICAL)


@contextlib.contextmanager
def _workers_ignore_sigint():
    """Start worker processes with SIGINT ignored (they inherit it, and Python then
    installs no KeyboardInterrupt handler in them): a Ctrl-C in the terminal reaches
    the whole process group, and only this process should act on it (keeping what
    finished, closing the cluster), not every worker with a traceback of its own."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


#: Seconds a ``--scheduler`` has to connect and answer as a Dask scheduler.
SCHEDULER_TIMEOUT = 20.0


def machine_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS says, else
    ``os.cpu_count()``; at least 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_workers(workers: int | None, samples: int) -> None:
    """Refuse a local cluster of ``workers`` processes (None: one per core) that has
    more workers than twice this machine's cores, or than a study of ``samples``
    samples has chunks (:func:`chunks`, with a thread a worker): each worker costs
    tens of MB and a second of start-up, and one without a chunk only idles. Raises
    :class:`ConfigError` naming ``--workers``, the limit and why."""
    if not workers:
        return
    cores = machine_cores()
    tasks = len(chunks(range(samples), workers))
    limits = [(2 * cores, f"twice this machine's {cores} core{'s' if cores > 1 else ''} ({2 * cores})"),
              (tasks, f"the study's {tasks} chunk{'s' if tasks > 1 else ''} of samples (a worker without one "
                      "would only idle)")]
    limit = min(n for n, _ in limits)
    if workers > limit:
        why = " and no more than ".join(text for n, text in limits if workers > n)
        raise ConfigError("--workers", workers, f"at most {limit} local workers: no more than {why}")


def scheduler_problem(address: str, timeout: float = SCHEDULER_TIMEOUT) -> str | None:
    """Why ``address`` is not a Dask scheduler this process can use, or None if it is.

    Connects with Dask's own comms (the scheme's backend, Dask's security
    configuration) and asks the server who it is (the ``identity`` call), all within
    ``timeout`` seconds: a listener that accepts and stays silent, or speaks another
    protocol (an HTTP server), is found out by the deadline, never waited on. Said in
    words before any connection: an address Dask cannot parse, a scheme it has no
    working backend for (``ucx://`` without UCX support), ``tls://`` without a TLS
    configuration; and a port where nothing accepts connections, at once."""
    import asyncio
    import socket
    from concurrent.futures import ThreadPoolExecutor

    from distributed.comm import connect
    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend
    from distributed.security import Security

    try:
        scheme, location = parse_address(address)
        backend = get_backend(scheme)
        if scheme == "inproc":
            return "the address of a scheduler in another process (inproc:// is within one process)"
        host, port = parse_host_port(location)
    except (ValueError, TypeError) as exc:
        return f"a scheduler address such as tcp://HOST:8786 ({exc})"
    if not host or not 0 < int(port) < 65536:
        return "a scheduler address such as tcp://HOST:8786 (a host name and a port from 1 to 65535)"
    try:
        backend.get_connector()
    except Exception as exc:  # noqa: BLE001 - a backend Dask lists but cannot use here
        if scheme == "ucx":
            return ("a Dask scheduler this machine can reach; ucx:// needs Dask's UCX support (the "
                    "distributed-ucxx package), which is not installed")
        return f"a scheme Dask can connect through here ({scheme}://: {type(exc).__name__}: {exc})"
    security = Security().get_connection_args("client")
    if scheme in ("tls", "wss") and security.get("ssl_context") is None:
        return (f"a Dask scheduler this machine can reach; {scheme}:// needs Dask's TLS configuration "
                "(distributed.comm.tls.ca-file, .client.cert and .client.key), and none is set")
    try:  # is anything there? (refused at once, rather than after Dask's retries)
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        return f"a running Dask scheduler; nothing accepts connections at {host}:{port} ({exc.strerror or exc})"

    async def identity():
        comm = await connect(address, timeout=timeout, **security)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    try:
        # a loop of its own, on a thread of its own: also from inside a running loop (Jupyter)
        with ThreadPoolExecutor(1) as pool:
            reply = pool.submit(asyncio.run, asyncio.wait_for(identity(), timeout)).result()
    except (asyncio.TimeoutError, OSError):  # connected, but no Dask handshake or answer by the deadline
        return (f"a Dask scheduler; the server there accepts connections but gave no Dask answer within "
                f"{timeout:g} s, so it is not one")
    except Exception as exc:  # noqa: BLE001 - whatever a foreign server makes Dask's protocol raise
        return f"a Dask scheduler; the server there does not speak Dask's protocol ({type(exc).__name__}: {exc})"
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        kind = reply.get("type") if isinstance(reply, dict) else None
        return f"a Dask scheduler; the server there is {'a Dask ' + str(kind) if kind else 'not one'}"
    return None


def _client(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler`` (an address, checked first by
    :func:`scheduler_problem`), else on a new :func:`local_cluster`. Raises
    :class:`ConfigError` naming ``--scheduler`` for one that cannot be used."""
    from distributed import Client

    if scheduler is not None:
        problem = scheduler_problem(scheduler)
        if problem is not None:
            raise ConfigError("--scheduler", scheduler, problem)
        try:
            return Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT:g}s"), None
        except Exception as exc:  # noqa: BLE001 - gone between the check and the connection
            raise ConfigError("--scheduler", scheduler, f"a running Dask scheduler ({type(exc).__name__}: "
                              f"{exc})") from None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def execute(spec: StudySpec, job: Job, values: np.ndarray, pending: list[int], blobs: dict[str, bytes],
            record: Callable[[int, list[dict]], None], workers: int | None, scheduler: str | None,
            digest: str) -> None:
    """Run the ``pending`` samples (indices into ``values``, :func:`design`'s rows)
    of ``job`` (the FMUs' bytes in ``blobs``, by SHA-256), calling ``record(sample,
    rows)`` for each: as it finishes in this process (``workers = 0``), else for a
    chunk's samples in turn as that chunk's task finishes (:func:`chunks`), on a new
    :func:`local_cluster` of ``workers`` or on ``scheduler``. ``digest`` names the
    Dask keys. Raises :class:`ConfigError` for a ``scheduler`` that cannot be used."""
    if workers == 0 and scheduler is None:
        for i in pending:
            record(i, run_sample(job, i, sample_parameters(spec, values[i]), blobs))
        return
    from distributed import as_completed

    if scheduler is None:  # no more local workers than chunks: one without a chunk would only idle
        n = workers or machine_cores()
        workers = min(n, len(chunks(pending, n)))
    client, cluster = _client(workers, scheduler)
    try:
        fmus = client.submit(fmu_blobs, blobs, key=f"omr-study-fmus-{digest[:16]}", pure=False)
        threads = sum(client.nthreads().values())
        futures = [client.submit(run_samples, job, [(i, sample_parameters(spec, values[i])) for i in chunk], fmus,
                                 key=f"omr-study-{digest[:16]}-{chunk[0]}", pure=False)
                   for chunk in chunks(pending, threads)]
        for future, done in as_completed(futures, with_results=True):
            for i, rows in done:
                record(i, rows)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
