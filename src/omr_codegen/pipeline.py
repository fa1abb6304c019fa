"""The pipeline's stages composed, each taking the previous stage's product:

    robot spec -> model (derive) -> lowered functions (lower) -> certificate
    -> C tree (emit) -> FMUs (fmu) -> runs (cosim) -> report

The certificate comes after lowering because its numerical-health half is about the
lowered numbers (the rounded observer matrices, the kernels at the input limits); the
lowering is lazy, so a certificate that fails on its gains never pays for it. The CLI
verbs and the tests call these; no stage re-derives or re-lowers what an earlier one
made.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from omr_codegen.spec import ControllerSpec, RobotSpec

if TYPE_CHECKING:
    from omr_codegen.lower import Lowered
    from omr_codegen.model import RobotModel


def default_controller(robot: RobotSpec, controller: ControllerSpec | None = None,
                       model: "RobotModel | Callable[[], RobotModel] | None" = None) -> ControllerSpec:
    """The controller a verb uses for ``robot``: ``controller`` (a file's) with its input
    gain resolved; without one, the paper's gains for the paper's robot (the reproduction
    of its experiments), and gains designed for any other robot
    (:func:`omr_codegen.design.design_gains`).

    ``model`` is ``robot``'s derivation, or a function returning it (None:
    :func:`~omr_codegen.model.derive`); it is asked for only when the gains need it (a
    design, or an input gain given by a rule), so a controller whose gains are numbers
    costs no derivation and no symbolic import."""
    from omr_codegen.spec import is_paper_robot, load_controller

    def derived() -> "RobotModel":
        if model is None:
            from omr_codegen.model import derive

            return derive(robot)
        return model() if callable(model) else model

    if controller is None:
        if not is_paper_robot(robot):
            from omr_codegen.design import design_gains

            return design_gains(derived(), robot).controller
        controller = load_controller()
    if controller.resolved:
        return controller
    from omr_codegen.design import resolve_controller

    return resolve_controller(derived(), robot, controller)


def lowered_for(robot: RobotSpec, controller: ControllerSpec | None = None, precision: str = "double") -> Lowered:
    """``robot``'s model (derivation cached per layout) lowered with ``controller`` (its
    input gain resolved; None: :func:`default_controller`) for C of ``precision``."""
    from omr_codegen.lower import lower
    from omr_codegen.model import derive

    model = derive(robot)
    return lower(model, robot, default_controller(robot, controller, model), precision)


def generated_stages(T_s: float) -> dict[str, Any]:
    """The subtrees of ``generated/``: the controller C (with the example program's
    recorded input at ``T_s``), then the FMU sources, which copy that C rather than
    redo it."""
    from omr_codegen.emit import render_controller
    from omr_codegen.fmu import render_fmu_sources
    from omr_codegen.scenarios import example_recording

    example = example_recording(T_s)
    return {
        "controller": lambda lowered, out, stamp: render_controller(lowered, out, stamp, example),
        "fmu": lambda lowered, out, stamp: render_fmu_sources(lowered, out, stamp,
                                                              controller_dir=out.parent / "controller"),
    }


def generate_tree(lowered: Lowered, certificate, out_dir: str | Path, **options: Any):
    """:func:`omr_codegen.emit.generate` with the standard subtrees, each a product of
    the cache (:mod:`omr_codegen.cache`, keyed by the subtree and the stamp: the build
    digest and the certificate), so a hit neither lowers nor renders."""
    import dataclasses

    from omr_codegen import cache
    from omr_codegen.emit import generate

    def cached(sub: str, stage: Any) -> Any:
        return lambda lowered, out, stamp: cache.files(f"generated-{sub}", dataclasses.asdict(stamp), out,
                                                       lambda: stage(lowered, out, stamp))

    stages = {sub: cached(sub, stage) for sub, stage in generated_stages(lowered.controller.T_s).items()}
    return generate(lowered, certificate, out_dir, stages=stages, **options)


def generate_for(robot: RobotSpec, controller: ControllerSpec | None, out_dir: str | Path, *, precision: str = "double",
                 **options: Any):
    """Derive, lower, certify and generate in one call."""
    from omr_codegen.certificate import certify_pipeline

    lowered = lowered_for(robot, controller, precision)
    return generate_tree(lowered, certify_pipeline(lowered), out_dir, **options)


def build_fmus_for(robot: RobotSpec, controller: ControllerSpec | None, out_dir: str | Path, *,
                   precision: str = "double", **options: Any):
    """Derive, lower, certify and build the three FMUs into ``out_dir``."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.fmu import build_fmus

    lowered = lowered_for(robot, controller, precision)
    return build_fmus(lowered, certify_pipeline(lowered), out_dir, **options)


def compile_fmus_for(robot: RobotSpec, controller: ControllerSpec | None, work: Path,
                     only: tuple[str, ...] | None = None, precision: str = "double") -> dict[str, Path]:
    """Derive, lower, certify and compile the FMUs in the scratch directory ``work``."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.emit import make_stamp
    from omr_codegen.fmu import compile_fmus

    lowered = lowered_for(robot, controller, precision)
    stamp = make_stamp(robot, lowered.controller, certify_pipeline(lowered), precision)
    return compile_fmus(lowered, stamp, work, only)
