"""Shared fixtures: the derived model (derived once per session) and a CLI runner."""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass

import os

import pytest
from hypothesis import HealthCheck, settings

# CI runs the property tests on a fixed sequence of examples (a red CI must be
# reproducible); locally they explore new examples on every run.
# Hypothesis' too_slow health check times the drawing of inputs by the wall clock, which
# a shared machine stretches (a 0.04 s draw took 37 s under pytest-xdist on a loaded
# 2-core machine): the tests never assert wall-clock times, so it is off everywhere.
settings.register_profile("ci", derandomize=True, print_blob=True, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("local", suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("ci" if os.environ.get("CI") else "local")

from omr_codegen.cli import main
from omr_codegen.model import derive


def _run_directory(tmp_path_factory):
    """This test run's directory that every pytest-xdist worker shares (the base
    temporary directory's parent under xdist, the base itself otherwise)."""
    base = tmp_path_factory.getbasetemp()
    return base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base


@pytest.fixture(scope="session", autouse=True)
def _session_cache(tmp_path_factory):
    """The content-addressed cache (:mod:`omr_codegen.cache`) of the whole test run, in
    its temporary directory (never the user's own cache), shared by every worker: a
    product (the built-in robot's model, certificate, FMUs) is built by the first test
    that needs it and found by the others. The cache is content-addressed and a hit
    gives the very bytes of a miss (tests/test_cache.py proves it for every verb), so a
    test's result does not depend on which test ran first; entries are filled
    atomically, so concurrent workers are safe."""
    from omr_codegen.cache import CACHE_ENV

    shared = _run_directory(tmp_path_factory) / "omr-cache-run"
    shared.mkdir(exist_ok=True)
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv(CACHE_ENV, str(shared))
        patch.delenv("OMR_CODEGEN_CACHE_SIZE", raising=False)
        patch.delenv("OMR_CODEGEN_NO_CACHE", raising=False)
        yield


@pytest.fixture(autouse=True)
def _own_cache(request, tmp_path_factory, monkeypatch):
    """A test marked ``own_cache`` (the cache's own tests, and those that watch a stage
    run: a failure injected into a build a hit would skip) gets an empty cache
    directory of its own, beside its tmp_path."""
    from omr_codegen.cache import CACHE_ENV

    if request.node.get_closest_marker("own_cache"):
        monkeypatch.setenv(CACHE_ENV, str(tmp_path_factory.mktemp("omr-cache")))


@pytest.fixture(scope="session")
def model():
    return derive()


@pytest.fixture(scope="session")
def default_fmus(tmp_path_factory):
    """The paper robot's three FMUs, built once per test run: under pytest-xdist the
    workers share one build (the first to take the lock builds, the others find it by
    its manifest's build digest, :func:`~omr_codegen.fmu.load_fmus`, which also checks
    every file's SHA-256). Under the sanitizer pass (where CasADi's code generator
    cannot run) the outer test builds them first and names their directory in
    OMR_TEST_FMUS; they are checked to be up to date."""
    from omr_codegen.errors import ConfigError
    from omr_codegen.pipeline import build_fmus_for
    from omr_codegen.fmu import load_fmus
    from omr_codegen.spec import load_controller, load_robot

    robot, controller = load_robot(), load_controller()
    if os.environ.get("OMR_TEST_FMUS"):
        return load_fmus(os.environ["OMR_TEST_FMUS"], robot, controller)
    return shared_build("default-fmus", tmp_path_factory, lambda d: load_fmus(d, robot, controller),
                        lambda d: build_fmus_for(robot, controller, d).fmus, ConfigError)


def shared_build(name, tmp_path_factory, find, build, missing):
    """``find(directory)``, or ``build(directory)`` when that raises ``missing``, in one
    directory of the test run shared by every pytest-xdist worker (the base temporary
    directory's parent under xdist), under an exclusive lock so that one worker builds
    and the others wait and find."""
    import fcntl

    root = _run_directory(tmp_path_factory)
    directory = root / f"shared-{name}"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            return find(directory)
        except missing:
            return build(directory)


@dataclass
class Result:
    code: int
    out: str
    err: str

    def json(self):
        return json.loads(self.out)


@pytest.fixture
def cli():
    """Run the CLI in-process; returns (exit status, stdout, stderr)."""

    def run(*argv: str) -> Result:
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(argv))
            except SystemExit as exc:  # --help / --version
                code = int(exc.code or 0)
        return Result(code, out.getvalue(), err.getvalue())

    return run


@pytest.fixture
def write(tmp_path):
    """Write a text file under tmp_path and return its path."""

    def _write(name: str, text: str):
        path = tmp_path / name
        path.write_text(text)
        return path

    return _write
