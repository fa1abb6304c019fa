"""Build the FMUs into an output directory, and find them there again: published
through the manifest with the build digest, so a later run uses them only when they
were built from exactly its inputs and are the very files written."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from omr_codegen import __version__
from omr_codegen.certificate import Certificate
from omr_codegen.emit import Stamp, build_digest, make_stamp, require_certificate
from omr_codegen.errors import ConfigError
from omr_codegen.fmu.archive import zip_fmu
from omr_codegen.fmu.compiler import FMI3_PLATFORM_TUPLES, available_platforms, compile_fmu, compiler_version, host_platform
from omr_codegen.fmu.render import render_fmu_sources
from omr_codegen.fmu.spec import check_variant, fmu_specs
from omr_codegen.fsutil import MANIFEST, owned_files, publish, scratch_directory, stage_record
from omr_codegen.spec import ControllerSpec, RobotSpec

if TYPE_CHECKING:
    from omr_codegen.lower import Lowered

#: Where `omr-codegen fmu` writes by default.
DEFAULT_FMU_DIR = Path("build/fmu")


@dataclass(frozen=True)
class BuiltFmus:
    """What :func:`build_fmus` wrote: the FMU paths by role (``omr_plant``, ``omr_pofc``,
    ``omr_rac``; the files are named by their modelIdentifier), the build digest, and
    the platforms each FMU carries a binary for."""

    root: Path
    fmus: dict[str, Path]
    inputs_sha256: str
    platforms: tuple[str, ...] = ("linux64",)


def compile_fmus(lowered: Lowered, stamp: Stamp, work: Path, only: tuple[str, ...] | None = None,
                 platforms: tuple[str, ...] = ("linux64",), fmi: str = "2", interface: str = "cs") -> dict[str, Path]:
    """Render, compile and zip the FMUs of ``lowered`` (all three, or the roles in ``only``:
    ``omr_plant``, ``omr_pofc``, ``omr_rac``) inside the scratch directory ``work``, each
    with a binary for every one of ``platforms`` (:data:`~omr_codegen.fmu.compiler.PLATFORMS`;
    the default, linux64, is what a co-simulation here runs); returns ``{role: path of the
    .fmu}``, each file named ``<modelIdentifier>.fmu``. The compilers run side by side,
    one a core. ``fmi`` and ``interface``: the FMI version and interface
    (:func:`~omr_codegen.fmu.spec.fmu_specs`: FMI 2.0 Co-Simulation by default; Model
    Exchange builds the plant only). Raises :class:`BuildError` if one fails.

    The FMUs are a product of the content-addressed cache (:mod:`omr_codegen.cache`):
    its key covers ``stamp`` (the build digest and the certificate), the roles, the
    FMI version and interface, the platforms and each one's compiler (its path,
    ``--version`` and ``OMR_EXTRA_CFLAGS``); on a hit the very bytes of the first build
    are written to ``work``."""
    import dataclasses

    from omr_codegen import cache
    from omr_codegen.fmu.compiler import PLATFORMS

    specs = [spec for spec in fmu_specs(lowered.robot, lowered.controller, lowered.precision, fmi, interface)
             if only is None or spec.role in only]
    compilers = {p: cache.compiler_identity(PLATFORMS[p].command()) for p in platforms}
    parts = {"stamp": dataclasses.asdict(stamp), "roles": [s.role for s in specs], "compilers": compilers,
             "fmi": fmi, "interface": interface, "extra_cflags": os.environ.get("OMR_EXTRA_CFLAGS", "")}
    names = [f"{spec.identifier}.fmu" for spec in specs]
    cache.files("fmus", parts, work, lambda: _compile_fmus(lowered, stamp, work, only, platforms, fmi, interface),
                names)
    return {spec.role: work / name for spec, name in zip(specs, names)}


def _compile_fmus(lowered: Lowered, stamp: Stamp, work: Path, only: tuple[str, ...] | None,
                  platforms: tuple[str, ...], fmi: str, interface: str) -> dict[str, Path]:
    """:func:`compile_fmus` without the cache."""
    from concurrent.futures import ThreadPoolExecutor

    specs = [spec for spec in fmu_specs(lowered.robot, lowered.controller, lowered.precision, fmi, interface)
             if only is None or spec.role in only]
    sources = work / "sources"
    render_fmu_sources(lowered, sources, stamp, tuple(s.role for s in specs), fmi=fmi, interface=interface)
    jobs = [(spec.identifier, platform) for spec in specs for platform in platforms]
    with ThreadPoolExecutor(max_workers=max(1, min(len(jobs), os.cpu_count() or 1))) as pool:
        futures = {job: pool.submit(compile_fmu, sources / job[0], work / "build" / job[0], job[1]) for job in jobs}
        binaries = {job: future.result() for job, future in futures.items()}  # the first failure, in order
    fmus = {}
    for spec in specs:
        fmus[spec.role] = work / f"{spec.identifier}.fmu"
        folder = (lambda p: FMI3_PLATFORM_TUPLES[p]) if fmi == "3" else (lambda p: p)  # noqa: E731
        zip_fmu(sources / spec.identifier, {folder(p): binaries[spec.identifier, p] for p in platforms},
                fmus[spec.role])
    return fmus


def build_fmus(lowered: Lowered, certificate: Certificate, out_dir: str | Path = DEFAULT_FMU_DIR, *,
               force: bool = False, allow_uncertified: bool = False, fmi: str = "2",
               interface: str = "cs") -> BuiltFmus:
    """Build the plant, POFC and RAC FMUs of ``lowered`` into ``out_dir``, each named
    ``<modelIdentifier>.fmu`` (:func:`~omr_codegen.fmu.spec.model_identifier`).

    Refuses (:class:`CertificateError`) unless ``certificate`` holds or
    ``allow_uncertified`` is set. The sources are always rendered afresh from the
    templates (nothing is reused, so nothing can be stale), compiled in a scratch
    directory and published: only files the tool owns are replaced (``force``
    overwrites others); the manifest records the build digest and the certificate.
    The controllers' C has ``lowered``'s precision (the plant is double either way);
    ``certificate`` must be the one of that precision. Every FMU carries a binary for
    each platform whose compiler is installed (:func:`available_platforms`: linux64,
    and win64 with mingw-w64); the manifest records them with their compilers' versions.
    ``fmi`` (``"2"`` or ``"3"``) and ``interface`` (``"cs"``, or ``"me"``: the Model
    Exchange plant alone) choose the FMI version and interface, recorded in the manifest
    (:func:`load_fmus` takes FMI 2.0 Co-Simulation builds only: the masters' kind).
    """

    check_variant(fmi, interface)
    require_certificate(certificate, allow_uncertified)
    stamp = make_stamp(lowered.robot, lowered.controller, certificate, lowered.precision)
    platforms = available_platforms()
    with scratch_directory("fmu") as scratch:
        built = compile_fmus(lowered, stamp, Path(scratch), platforms=platforms, fmi=fmi, interface=interface)
        about = {"generator": f"omr_codegen {__version__}", "build_sha256": stamp.digest,
                 "precision": stamp.precision, "fmi": f"{fmi}.0", "interface": interface,
                 "platforms": {platform: compiler_version(platform) for platform in platforms},
                 "certificate": {"sha256": stamp.certificate_sha256, "holds": certificate.holds,
                                 "summary": stamp.certificate_summary}}
        published = publish({p.name: p for p in built.values()}, out_dir, stage="fmu", force=force, prune=True,
                            about=about)
    return BuiltFmus(published.root, {k: published.root / p.name for k, p in built.items()}, stamp.digest,
                     platforms)


def load_fmus(directory: str | Path, robot: RobotSpec, controller: ControllerSpec,
              option: str = "--fmus", precision: str = "double") -> dict[str, Path]:
    """The FMUs that :func:`build_fmus` wrote into ``directory``, checked to be built
    from exactly these inputs (robot, controller, precision, templates, generator) and to be
    the very files it wrote (their SHA-256 against its manifest, which covers every
    platform's binary inside): never stale, never swapped or damaged, and with a binary
    for this platform. Returns ``{role: path}`` as :func:`build_fmus` does. Raises
    :class:`ConfigError` naming ``option`` otherwise."""
    root = Path(directory)
    record = stage_record(root, "fmu")
    if record is None:
        raise ConfigError(option, str(root), f"a directory written by `omr-codegen fmu` (its {MANIFEST} "
                          "records no fmu run)")
    built, expected = record.get("build_sha256"), build_digest(robot, controller, precision)
    if built != expected:
        raise ConfigError(option, str(root), f"FMUs built from these inputs (its manifest has build sha256 "
                          f"{str(built)[:12]}, these inputs give {expected[:12]}): rebuild with `omr-codegen fmu`")
    variant = (record.get("fmi", "2.0"), record.get("interface", "cs"))
    if variant != ("2.0", "cs"):
        raise ConfigError(option, str(root), f"FMI 2.0 Co-Simulation FMUs, which the masters run (its manifest "
                          f"records FMI {variant[0]} {variant[1]}): build them with `omr-codegen fmu`")
    host = host_platform()
    if host not in (record.get("platforms") or {}):
        raise ConfigError(option, str(root), f"FMUs with {host} binaries (its manifest records "
                          f"{', '.join(record.get('platforms') or {}) or 'none'}): rebuild with `omr-codegen fmu`")
    owned = owned_files(root)
    fmus = {spec.role: root / f"{spec.identifier}.fmu" for spec in fmu_specs(robot, controller, precision)}
    for path in fmus.values():
        if not path.is_file():
            raise ConfigError(option, str(root), f"a directory holding {path.name}")
        entry = owned.get(path.name)
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if entry is None or entry.stage != "fmu" or entry.hashes != (digest,):
            raise ConfigError(option, str(path), "the FMU `omr-codegen fmu` wrote there (its SHA-256 differs from "
                              "the manifest's: replaced or damaged since, or left by an interrupted run); "
                              "rebuild with `omr-codegen fmu`")
    return fmus
