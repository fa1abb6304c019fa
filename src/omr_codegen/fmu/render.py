"""Render each FMU's sources and ``modelDescription.xml`` from its :class:`FmuSpec`:
the invariant FMI runtime copied unchanged, the model file of its kind, the plant's
CasADi kernel or the generated controller C, and ``config.h``."""

from __future__ import annotations

import hashlib
import shutil
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

from omr_codegen import __version__
from omr_codegen.emit import c_comment, environment, kernel_header, provenance, render_controller
from omr_codegen.fmu.spec import MAX_STEPS_PER_CALL, UNITS, FmuSpec, fmu_specs, shaft_names
from omr_codegen.fsutil import write_text

if TYPE_CHECKING:  # the lowering is imported where the sources are rendered: the FMU
    # package's cached builds need no SymPy
    from omr_codegen.lower import Lowered, PlantKernels

#: Files of the invariant FMI runtime, copied unchanged into every FMU's sources (FMI
#: 2.0; an FMI 3.0 FMU has fmi3_glue.c instead of fmi2_glue.c: :func:`runtime`).
RUNTIME = ("fmi2_glue.c", "omr_fmu.h")


def runtime(spec: FmuSpec) -> tuple[str, ...]:
    """The invariant files copied unchanged into ``spec``'s sources: the glue of its FMI
    version, ``omr_fmu.h``, its model file, and for Model Exchange the plant's part for it."""
    files = (f"fmi{spec.fmi}_glue.c", "omr_fmu.h", f"model_{spec.kind}.c")
    return files + (("omr_fmu_me.h", "model_plant_me.c") if spec.interface == "me" else ())


#: The modelDescription.xml template of each FMI version.
MODEL_DESCRIPTION = {"2": "fmu/modelDescription.xml.jinja", "3": "fmu/modelDescription3.xml.jinja"}


def _c_double(value: float | None, default: str) -> str:
    if value is None:
        return default
    return repr(float(value)) if value == value else "NAN"


def _guid(spec: FmuSpec, digest: str, sources: dict[str, str]) -> str:
    h = hashlib.sha256(f"{spec.identifier}:{digest}".encode())
    for name in sorted(sources):
        h.update(name.encode())
        h.update(sources[name].encode())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16])) + "}"


def _context(spec: FmuSpec, guid: str, digest: str, template: str,
             plant: PlantKernels | None) -> dict[str, object]:
    from omr_codegen.lower import plant_parameters, plant_state_size

    rows = []
    for i, v in enumerate(spec.variables):
        rows.append({
            "index": i + 1, "vr": i, "name": v.name, "causality": v.causality, "variability": v.variability,
            "initial": v.initial, "description": v.description, "unit": v.unit,
            "start": None if v.start is None else repr(float(v.start)),
            "min": None if v.minimum is None else repr(float(v.minimum)),
            "max": None if v.maximum is None else repr(float(v.maximum)),
            "c_start": _c_double(v.start, "0.0"), "c_min": _c_double(v.minimum, "-HUGE_VAL"),
            "c_max": _c_double(v.maximum, "HUGE_VAL"),
            "c_causality": "OMR_" + v.causality.upper(),
        })
    index = {v.name: i + 1 for i, v in enumerate(spec.variables)}
    # FMI 2.0 refers to variables by index (from 1), FMI 3.0 by value reference (from 0)
    ref = index if spec.fmi == "2" else {v.name: i for i, v in enumerate(spec.variables)}
    for row, v in zip(rows, spec.variables):
        row["dependencies"] = " ".join(str(i) for i in sorted(ref[n] for n in v.depends))
        row["dependencies_kind"] = " ".join("dependent" for _ in v.depends)
        row["initial_dependencies"] = " ".join(str(i) for i in sorted(ref[n] for n in v.initial_depends))
        row["derivative"] = None if v.derivative is None else ref[v.derivative]
    used = sorted({v.unit for v in spec.variables if v.unit})
    return {
        "header": provenance(template, digest), "id": spec.identifier, "guid": guid, "spec": spec,
        "version": __version__, "variables": rows, "outputs": [r for r in rows if r["causality"] == "output"],
        "max_steps": MAX_STEPS_PER_CALL,
        "units": [{"name": u, "base": UNITS[u]} for u in used], "kind": spec.kind,
        "motor_vrs": [spec.vr(n) for n in spec.motors],
        "plant_param_vrs": [spec.vr(n) for n in plant_parameters(len(spec.motors))] if spec.kind == "plant" else [],
        "plant_nx": plant_state_size(len(spec.motors)) if spec.kind == "plant" else 0,
        "plant_nc": plant.constants.size1_out(0) if spec.kind == "plant" else 0,
        "plant_nd": plant.inputs.size1_out(0) if spec.kind == "plant" else 0,
        "shaft_vrs": [spec.vr(n) for n in shaft_names(len(spec.motors))] if spec.kind == "plant" else [],
        "wheel_vrs": [[spec.vr(f"wheel{i}_{k}") for k in ("x", "y", "heading", "roller")]
                      for i in range(1, len(spec.motors) + 1)] if spec.kind == "plant" else [],
        "magic": int(guid.strip("{}").replace("-", "")[:8], 16),
        "fmi3": spec.fmi == "3", "me": spec.interface == "me", "time_vr": len(spec.variables),
        "derivatives": [r for r in rows if r["derivative"] is not None],
        "me_derivative_vrs": [spec.vr(n) for n in spec.derivatives[3:]],
        # FMI 2.0's InitialUnknowns of Model Exchange: the outputs, then the derivatives
        "initial_unknowns": sorted([r for r in rows if r["causality"] == "output" or r["derivative"] is not None],
                                   key=lambda r: r["index"]),
    }


def render_fmu_sources(lowered: Lowered, out: Path, digest: str, only: tuple[str, ...] | None = None,
                       controller_dir: Path | None = None, fmi: str = "2", interface: str = "cs") -> list[str]:
    """Write each FMU's ``modelDescription.xml`` and ``sources/`` under ``out/<identifier>/``
    (all three, or the roles in ``only``: ``omr_plant``, ``omr_pofc``, ``omr_rac``) for
    ``lowered``'s robot and controller, the controllers in ``lowered``'s precision.
    ``controller_dir`` is the already rendered controller tree of the same inputs to copy
    from (else it is rendered here, with no example input). Returns the paths relative
    to ``out``. ``fmi`` and ``interface``: the FMI version and interface
    (:func:`~omr_codegen.fmu.spec.fmu_specs`; the default, FMI 2.0 Co-Simulation, is what
    ``generated/`` holds).
    """
    env = environment()
    written: list[str] = []
    specs = [spec for spec in fmu_specs(lowered.robot, lowered.controller, lowered.precision, fmi, interface)
             if only is None or spec.role in only]
    own_controller = controller_dir is None
    if own_controller:
        controller_dir = out / "_controller"
        render_controller(lowered, controller_dir, digest, example_input="")
    if any(spec.kind == "plant" for spec in specs):
        plant = lowered.plant
        for kernel in (plant.constants, plant.inputs, plant.step, plant.step_eq1, plant.step_small,
                       plant.step_eq1_small):
            write_text(out / "_plant" / f"{kernel.name()}.h", kernel_header(kernel, digest))
    if any(spec.interface == "me" for spec in specs):  # the right-hand side the RK4 kernel steps
        from omr_codegen.lower import plant_rhs

        rhs = plant_rhs(lowered.model, terms=lowered.plant_terms)
        write_text(out / "_plant" / f"{rhs.name()}.h", kernel_header(rhs, digest))
    copies = {
        "plant": [out / "_plant" / f"omr_plant_{part}.h"
                  for part in ("constants", "inputs", "kernel", "kernel_eq1", "kernel_small", "kernel_eq1_small")],
        "pofc": [controller_dir / f for f in ("omr_pofc.c", "omr_pofc.h", "omr_real.h", "omr_status.h")],
        "rac": [controller_dir / f for f in ("omr_rac.c", "omr_rac.h", "omr_real.h", "omr_status.h")],
    }
    for spec in specs:
        root = out / spec.identifier
        src = root / "sources"
        files: dict[str, str] = {}
        for name in runtime(spec):
            text = env.loader.get_source(env, f"fmu/{name}")[0]  # type: ignore[union-attr]
            files[name] = c_comment(provenance(f"fmu/{name} (copied unchanged)", digest)) + text
        for path in copies[spec.kind] + ([out / "_plant" / "omr_plant_rhs.h"] if spec.interface == "me" else []):
            files[path.name] = path.read_text()
        guid = _guid(spec, digest, files)
        for name, text in files.items():
            write_text(src / name, text)
        for template, target in (("fmu/config.h.jinja", src / "config.h"),
                                 ("fmu/buildDescription.xml.jinja", src / "buildDescription.xml"),
                                 (MODEL_DESCRIPTION[spec.fmi], root / "modelDescription.xml")):
            context = _context(spec, guid, digest, template, lowered.plant if spec.kind == "plant" else None)
            write_text(target, env.get_template(template).render(**context))
        written += [str(p.relative_to(out)) for p in sorted(root.rglob("*")) if p.is_file()]
    if own_controller:
        shutil.rmtree(controller_dir)
    shutil.rmtree(out / "_plant", ignore_errors=True)
    return written
