"""The whole certificate of a robot and its controllers: the symbolic passivity
properties of the derived model, the observer's error polynomial for each channel,
the numerical health of the constants that will be emitted, and the closed loop those
constants make with the robot (:mod:`omr_codegen.closedloop`).

``verify`` prints it; ``generate`` and ``fmu`` refuse to emit unless it holds.
"""

from __future__ import annotations

from omr_codegen.closedloop import CLOSED_LOOP_CHECKS, analyse, closed_loop_checks
from omr_codegen.health import numerical_health
from omr_codegen.lower import Lowered, lower
from omr_codegen.observer import verify_observer
from omr_codegen.passivity import Certificate, Check, certify
from omr_codegen.spec import ControllerSpec, RobotSpec

__all__ = ["certify_pipeline", "certify_inputs"]


def certify_pipeline(lowered: Lowered, passivity: Certificate | None = None) -> Certificate:
    """Every check the pipeline relies on: the passivity of the model, the observer's
    error polynomial per channel, the numerical health of the lowered functions (their
    model, robot and controller are ``lowered``'s) and, when those hold, the closed loop's
    gate (the analysis rides along as ``closed_loop``).

    ``passivity`` is :func:`~omr_codegen.passivity.certify` of ``lowered``'s model and
    robot when the caller has it already: it depends on the model and the robot, not
    on the gains, so one proof serves every controller of the robot (the report's
    K_d = 0 run); the gain-dependent checks are made here for each. Returns a
    :class:`Certificate`; it holds only when every check holds.
    """
    controller = lowered.controller
    cert = certify(lowered.model, lowered.robot) if passivity is None else passivity
    for channel, omega in zip(("x", "y", "theta"), controller.pofc.omega_o):
        cert = cert + verify_observer(controller.pofc.order, omega, channel=channel)
    model_holds = cert.holds
    health = numerical_health(lowered)
    cert = cert + health
    finite = {c.name: c.holds for c in health.checks}
    finite = finite.get("constants finite", False) and finite.get("kernels finite at the input limits", True)
    if not (model_holds and finite):
        # the loop of constants (or of products of them) that are not finite, or of a model
        # that is not sound, says nothing: its checks fail (never vanish) and say why
        why = "not analysed: " + ("the model's certificate fails" if not model_holds else
                                  "the controller's constants or kernels are not finite")
        return cert + Certificate(tuple(Check(name, False, why) for name in CLOSED_LOOP_CHECKS))
    analysis = analyse(lowered)
    return cert + Certificate(closed_loop_checks(lowered, analysis).checks, analysis)


def certify_inputs(robot: RobotSpec, controller: ControllerSpec, precision: str = "double") -> Certificate:
    """:func:`certify_pipeline` for ``robot`` from scratch (derivation cached), the
    numerical health in ``precision``."""
    from omr_codegen.model import derive

    return certify_pipeline(lower(derive(robot), robot, controller, precision))
