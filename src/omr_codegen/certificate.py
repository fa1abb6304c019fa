"""The whole certificate of a robot and its controllers: the symbolic passivity
properties of the derived model, the observer's error polynomial for each channel,
the numerical health of the constants that will be emitted, and the closed loop those
constants make with the robot (:mod:`omr_codegen.closedloop`).

``verify`` prints it; ``generate`` and ``fmu`` refuse to emit unless it holds.

:class:`Check` and :class:`Certificate` are plain data, defined in this module because it
imports no SymPy at its top (the proofs that need it import these, not the other way
round): a certificate read back from the cache costs no symbolic import.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from omr_codegen.spec import ControllerSpec, RobotSpec

if TYPE_CHECKING:
    from omr_codegen.lower import Lowered

__all__ = ["Certificate", "Check", "certify_pipeline", "certify_inputs"]


@dataclass(frozen=True)
class Check:
    """One certified property: its name, whether it holds, and why."""

    name: str
    holds: bool
    detail: str

    def __post_init__(self) -> None:
        object.__setattr__(self, "holds", bool(self.holds))  # never a NumPy or SymPy boolean

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "holds": self.holds, "detail": self.detail}


@dataclass(frozen=True)
class Certificate:
    """A list of checks; it holds when every check holds. ``closed_loop`` carries the
    closed-loop analysis its gate was decided on (:mod:`omr_codegen.closedloop`), when
    the certificate has one, for ``verify`` and the stamp of generated files."""

    checks: tuple[Check, ...] = field(default_factory=tuple)
    closed_loop: object = field(default=None, compare=False)

    @property
    def holds(self) -> bool:
        return all(c.holds for c in self.checks)

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if not c.holds]

    def __add__(self, other: "Certificate") -> "Certificate":
        loop = other.closed_loop if other.closed_loop is not None else self.closed_loop
        return Certificate(self.checks + other.checks, loop)

    def as_dict(self) -> dict[str, object]:
        return {"holds": self.holds, "checks": [c.as_dict() for c in self.checks]}

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of every check (name, result, detail)."""
        import hashlib
        import json

        blob = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def summary(self) -> str:
        """One line: how many checks hold, and the failing ones by name."""
        n, bad = len(self.checks), self.failures
        if not bad:
            return f"holds ({n} of {n} checks)"
        return f"FAILS ({n - len(bad)} of {n} checks hold; failing: {', '.join(c.name for c in bad)})"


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
    from omr_codegen.closedloop import CLOSED_LOOP_CHECKS, analyse, closed_loop_checks
    from omr_codegen.health import numerical_health
    from omr_codegen.observer import verify_observer
    from omr_codegen.passivity import certify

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
    from omr_codegen.lower import lower
    from omr_codegen.model import derive

    return certify_pipeline(lower(derive(robot), robot, controller, precision))
