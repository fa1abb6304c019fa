"""Package the plant and both controllers as FMI 2.0 Co-Simulation FMUs (or FMI 3.0
ones, and a Model Exchange plant in either version: :data:`FMI_VERSIONS`,
:data:`INTERFACES`), each named
by its modelIdentifier (:func:`model_identifier`: a digest of what it is built from) and
found by its role (``omr_plant``, ``omr_pofc``, ``omr_rac``).

One :class:`FmuSpec` per FMU holds every variable's name, value reference,
causality, unit, start value and bounds; ``modelDescription.xml`` and the C
``config.h`` both render from it, so they cannot drift apart. The FMI glue
(state machine, argument checks, logging, FMU state) is one invariant C file
under ``templates/fmu/``; each FMU adds a small model file (plant, POFC, RAC)
and the plant's CasADi kernel or the generated controller C, copied unchanged.

:func:`render_fmu_sources` writes the sources (part of ``generated/``);
:func:`build_fmus` compiles them with gcc against the FMI 2.0 headers shipped in
FMPy and zips each FMU deterministically. The shared objects export the unprefixed
``fmi2*`` functions only; for static linking, compile ``sources/`` with
``FMI2_FUNCTION_PREFIX`` set to :func:`function_prefix` and several FMUs link into
one binary.

The package holds the five jobs apart: :mod:`~omr_codegen.fmu.spec` (what each FMU
is), :mod:`~omr_codegen.fmu.render` (its sources), :mod:`~omr_codegen.fmu.compiler`
(the shared object), :mod:`~omr_codegen.fmu.archive` (the zip) and
:mod:`~omr_codegen.fmu.cache` (building into a directory, finding them again).
"""

from omr_codegen.fmu.archive import zip_fmu
from omr_codegen.fmu.cache import DEFAULT_FMU_DIR, BuiltFmus, build_fmus, compile_fmus, load_fmus
from omr_codegen.fmu.compiler import CFLAGS, FMI_HEADERS, compile_fmu
from omr_codegen.fmu.render import RUNTIME, render_fmu_sources
from omr_codegen.fmu.spec import (FMI_VERSIONS, INTERFACES, MAX_STEPS_PER_CALL, FmuSpec, Variable, check_variant,
                                  fmu_specs, function_prefix, model_identifier, motor_names, plant_spec, pofc_spec,
                                  rac_spec)

__all__ = ["CFLAGS", "DEFAULT_FMU_DIR", "FMI_HEADERS", "FMI_VERSIONS", "INTERFACES", "MAX_STEPS_PER_CALL", "RUNTIME", "BuiltFmus", "FmuSpec",
           "Variable", "build_fmus", "check_variant", "compile_fmu", "compile_fmus", "fmu_specs", "function_prefix", "load_fmus",
           "model_identifier", "motor_names", "plant_spec", "pofc_spec", "rac_spec", "render_fmu_sources", "zip_fmu"]
