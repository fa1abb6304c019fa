"""The FMUs' specs: one :class:`FmuSpec` per FMU holds every variable's name, value
reference, causality, unit, start value and bounds; ``modelDescription.xml``, the C
``config.h`` and the co-simulation's port names all come from it.

Model identifiers: ``omr_plant_<digest>``, ``omr_pofc_<f64|f32>_<digest>`` and
``omr_rac_<f64|f32>_<digest>`` (:func:`model_identifier`), the digest the first 8 hex
digits of SHA-256 over what the FMU is built from: the robot for the plant (it is double
either way and takes no gains), the robot, the controller file and the precision for a
controller. Two robots' (or gain sets', or precisions') FMUs therefore never share an
identifier, so they link into one binary, and the name says a controller's precision.
A digest rather than a name key in the robot file: it needs nothing from the user, and a
name could not tell two gain sets or two edits of one robot apart. The identifier names
the model; the GUID (from the inputs and every source) names the exact build.

FMI versions and interfaces (:data:`FMI_VERSIONS`, :data:`INTERFACES`): the default is
FMI 2.0 Co-Simulation. FMI 3.0 Co-Simulation FMUs of all three, and a Model Exchange
plant in either version, come from the same specs; their identifiers carry the variant
(``omr_plant_fmi3_<digest>``, ``omr_plant_fmi2me_<digest>``, ``omr_pofc_f64_fmi3_<digest>``),
with the variant in the digest, so no two variants of one model share an identifier
(and the default identifiers are those of before the variants).
"""

from __future__ import annotations

import dataclasses
import hashlib
import re
from dataclasses import dataclass

from omr_codegen.spec import INPUT_LIMIT, ROBOT_RANGE, ControllerSpec, RobotSpec, plant_start_values

#: The FMI versions an FMU can be built for (the first is the default).
FMI_VERSIONS = ("2", "3")

#: The FMI interfaces: Co-Simulation (all three FMUs, the default), Model Exchange (the
#: plant only: the controllers are sampled, they have no continuous-time form).
INTERFACES = ("cs", "me")

#: The port names the co-simulation connects (the variables below carry them).
POSE = ["x", "y", "theta"]
VELOCITY = ["vx", "vy", "omega"]
DISTURBANCE = ["w_x", "w_y", "w_theta"]
REFERENCE = [f"{s}_d" for s in POSE]
REFERENCE_RATES = ["vx_d", "vy_d", "omega_d", "ax_d", "ay_d", "alpha_d"]
POFC_INPUTS = POSE + REFERENCE
RAC_INPUTS = POSE + VELOCITY + REFERENCE + REFERENCE_RATES

#: Most RK4 substeps (plant) or controller samples one fmi2DoStep may take; a longer
#: step is refused with fmi2Error and a log line (about a second of CPU at the cap).
MAX_STEPS_PER_CALL = 1_000_000

UNITS = {  # name -> SI base-unit exponents (FMI 2.0 UnitDefinitions)
    "V": {"kg": 1, "m": 2, "s": -3, "A": -1}, "m": {"m": 1}, "rad": {"rad": 1}, "s": {"s": 1},
    "m/s": {"m": 1, "s": -1}, "rad/s": {"rad": 1, "s": -1}, "m/s2": {"m": 1, "s": -2},
    "rad/s2": {"rad": 1, "s": -2}, "kg": {"kg": 1}, "kg.m2": {"kg": 1, "m": 2},
    "N.m": {"kg": 1, "m": 2, "s": -2}, "N.m/A": {"kg": 1, "m": 2, "s": -2, "A": -1},
    "V.s/rad": {"kg": 1, "m": 2, "s": -2, "A": -1, "rad": -1}, "N.m.s/rad": {"kg": 1, "m": 2, "s": -1, "rad": -1},
    "Ohm": {"kg": 1, "m": 2, "s": -3, "A": -2},
}

ROBOT_UNITS = {"m": "kg", "I_v": "kg.m2", "r": "m", "I_0": "kg.m2", "k_t": "N.m/A",
               "k_b": "V.s/rad", "n": "", "b_0": "N.m.s/rad", "R_a": "Ohm"}


@dataclass(frozen=True)
class Variable:
    """One FMI scalar variable (all are Real). ``minimum`` and ``maximum`` are inclusive
    (FMI's ``min`` and ``max``; None: unbounded).

    For an output, ``depends`` names the inputs it depends on directly at a communication
    point, and ``initial_depends`` the inputs and parameters it depends on in
    Initialization Mode (``<ModelStructure>``; empty: none). ``derivative`` (Model
    Exchange) names the continuous state this variable is the time derivative of.
    """

    name: str
    causality: str
    description: str
    unit: str = ""
    start: float | None = None
    minimum: float | None = None
    maximum: float | None = None
    variability: str = "continuous"
    depends: tuple[str, ...] = ()
    initial_depends: tuple[str, ...] = ()
    derivative: str | None = None

    @property
    def initial(self) -> str | None:
        if self.causality == "output":
            return "calculated"
        if self.causality in ("parameter",) or self.variability == "constant":
            return "exact"
        return None


@dataclass(frozen=True)
class FmuSpec:
    """An FMU: identifier, description, model kind and its variables (vr = position),
    its FMI version (:data:`FMI_VERSIONS`) and interface (:data:`INTERFACES`)."""

    identifier: str
    description: str
    kind: str
    variables: tuple[Variable, ...]
    sources: tuple[str, ...]
    stop_time: float = 30.0
    step_size: float = 0.01
    fmi: str = "2"
    interface: str = "cs"

    @property
    def states(self) -> list[str]:
        """Model Exchange: the continuous states, in the kernel's order (the variables
        some ``derivative`` names)."""
        return [v.derivative for v in self.variables if v.derivative]

    @property
    def derivatives(self) -> list[str]:
        """Model Exchange: the state derivatives, in the order of :attr:`states`."""
        return [v.name for v in self.variables if v.derivative]

    @property
    def role(self) -> str:
        """What the FMU is for, ``omr_plant``, ``omr_pofc`` or ``omr_rac``: the key the
        build's ``{role: path}`` maps use, the same for every robot (the identifier is not)."""
        return f"omr_{self.kind}"

    def vr(self, name: str) -> int:
        for i, v in enumerate(self.variables):
            if v.name == name:
                return i
        raise KeyError(name)

    def names(self, causality: str) -> list[str]:
        return [v.name for v in self.variables if v.causality == causality]

    @property
    def motors(self) -> list[str]:
        """The motor-voltage ports ``u1 .. uN``: the plant's inputs, a controller's outputs."""
        return [v.name for v in self.variables if is_motor(v.name)]

    @property
    def feedthrough(self) -> bool:
        """Does any output depend directly on an input?"""
        return any(v.depends for v in self.variables)


#: Bounds of a strictly positive parameter: the robot file's own range (FMI bounds are
#: inclusive, so ``min="0.0"`` would admit the zero the FMU refuses).
POSITIVE = ROBOT_RANGE


def _param(name: str, start: float, unit: str, description: str, minimum: float | None = 0.0,
           maximum: float | None = None, positive: bool = False) -> Variable:
    if positive:
        minimum, maximum = POSITIVE[0], POSITIVE[1] if maximum is None else maximum
    return Variable(name, "parameter", description, unit, start, minimum, maximum, "fixed")


def is_motor(name: str) -> bool:
    """Is ``name`` a motor-voltage port, ``u1 .. uN``?"""
    return re.fullmatch(r"u[1-9][0-9]*", name) is not None


def motor_names(count: int) -> list[str]:
    """The motor-voltage ports ``u1 .. u<count>`` (plant inputs, controller outputs)."""
    return [f"u{i}" for i in range(1, count + 1)]


def shaft_names(count: int) -> list[str]:
    """The plant's motor-shaft angle outputs ``phi1 .. phi<count>`` (the encoders' signal)."""
    return [f"phi{i}" for i in range(1, count + 1)]


def plant_spec(robot: RobotSpec, fmi: str = "2", interface: str = "cs") -> FmuSpec:
    """The plant FMU of ``robot``: eq. 1 plus the effects it leaves out (all defaulting
    to off), with every physical parameter and each wheel's geometry a parameter whose
    start value is the robot file's, so a study can vary the true robot without
    recompiling. For FMI version ``fmi`` and ``interface`` (Model Exchange: the pose,
    velocity and shaft-angle outputs are the continuous states, and the accelerations
    ``ax``, ``ay``, ``alpha`` and shaft rates ``phidot1 ..`` are added as their
    derivatives, after every other variable)."""
    from dataclasses import fields

    count = robot.wheel_count
    pose = [("x", "m", "x position, world frame"), ("y", "m", "y position, world frame"),
            ("theta", "rad", "heading, world frame")]
    variables = [Variable(u, "input", f"voltage of motor {u[1:]}", "V", 0.0) for u in motor_names(count)]
    variables += [Variable(n, "output", d, u, initial_depends=(f"{n}0",)) for n, u, d in pose]
    variables += [Variable("vx", "output", "x velocity, world frame", "m/s"),
                  Variable("vy", "output", "y velocity, world frame", "m/s"),
                  Variable("omega", "output", "angular rate", "rad/s")]
    variables += [Variable(phi, "output", f"true angle of motor shaft {phi[3:]} (after the gear: what its encoder "
                           "reads), 0 at the start", "rad") for phi in shaft_names(count)]
    start = plant_start_values(robot)
    docs = {f.name: f.metadata["doc"] for f in fields(RobotSpec)}
    for name in RobotSpec.shared_names():
        variables.append(_param(name, start[name], ROBOT_UNITS[name], docs[name], positive=True))
    for i in range(1, count + 1):
        variables += [
            _param(f"wheel{i}_x", start[f"wheel{i}_x"], "m", f"wheel {i}'s contact point, body x", None),
            _param(f"wheel{i}_y", start[f"wheel{i}_y"], "m", f"wheel {i}'s contact point, body y", None),
            _param(f"wheel{i}_heading", start[f"wheel{i}_heading"], "rad",
                   f"wheel {i}'s rolling direction, from body x, counter-clockwise", None),
            _param(f"wheel{i}_roller", start[f"wheel{i}_roller"], "rad",
                   f"wheel {i}'s roller angle from its rolling direction, counter-clockwise seen from above "
                   "(0 omni, +-pi/4 mecanum)", -1.5, maximum=1.5),
        ]
    variables += [
        _param("x0", 0.0, "m", "initial x position", None), _param("y0", 0.0, "m", "initial y position", None),
        _param("theta0", 0.0, "rad", "initial heading", None),
        _param("tau_coulomb", 0.0, "N.m", "Coulomb friction torque at each motor shaft, "
               "-tau_coulomb phidot/sqrt(phidot^2 + omega_coulomb^2)"),
        _param("omega_coulomb", 1.0, "rad/s", "motor-shaft speed that regularises the Coulomb friction sign",
               positive=True),
        _param("c_roll", 0.0, "", "roller-floor rolling-resistance coefficient: force per normal load at each "
               "contact, opposing the contact point's velocity"),
        _param("v_roll", 1e-3, "m/s", "contact speed that regularises the rolling-resistance direction",
               positive=True),
        _param("payload_mass", 0.0, "kg", "payload mass added at payload_time"),
        _param("payload_inertia", 0.0, "kg.m2", "payload moment of inertia about the centre, added at payload_time"),
        _param("payload_time", 0.0, "s", "time at which the payload is added", None),
        _param("u_max", 24.0, "V", "motor voltage saturation", positive=True),
        _param("u_deadband", 0.0, "V", "symmetric dead band of the motor drivers"),
        _param("drive_gain", 1.0, "", "the motor drivers' voltage gain: volts at the motor per volt commanded, "
               "after saturation and dead band (a battery off its nominal voltage; it multiplies eq. 1's B)",
               positive=True),
        _param("h_max", 1e-3, "s", f"largest internal RK4 step; a communication step needing more than "
               f"{MAX_STEPS_PER_CALL} of them is refused", maximum=1e-3, positive=True),
    ]
    if interface == "me":
        derivative = {"vx": "x", "vy": "y", "omega": "theta"}
        variables = [dataclasses.replace(v, derivative=derivative[v.name]) if v.name in derivative else v
                     for v in variables]
        variables += [Variable(n, "local", d, u, derivative=of) for n, u, d, of in (
            ("ax", "m/s2", "x acceleration, world frame", "vx"), ("ay", "m/s2", "y acceleration, world frame", "vy"),
            ("alpha", "rad/s2", "angular acceleration", "omega"))]
        variables += [Variable(f"phidot{i}", "local", f"rate of motor shaft {i}", "rad/s", derivative=f"phi{i}")
                      for i in range(1, count + 1)]
        sources = (_glue(fmi), "model_plant.c", "model_plant_me.c")
        what = "right-hand side for Model Exchange"
    else:
        sources, what = (_glue(fmi), "model_plant.c"), "RK4"
    return FmuSpec(model_identifier("plant", robot, fmi=fmi, interface=interface),
                   f"{count}-wheeled omnidirectional robot, eq. 1 plus unmodeled effects ({what})",
                   "plant", tuple(variables), sources, fmi=fmi, interface=interface)


def _glue(fmi: str) -> str:
    """The invariant FMI runtime of FMI version ``fmi``."""
    return f"fmi{fmi}_glue.c"


def check_variant(fmi: str, interface: str) -> None:
    """Raise :class:`~omr_codegen.errors.ConfigError` unless ``fmi`` is one of
    :data:`FMI_VERSIONS` and ``interface`` one of :data:`INTERFACES`."""
    from omr_codegen.errors import ConfigError

    if fmi not in FMI_VERSIONS:
        raise ConfigError("--fmi", fmi, " or ".join(FMI_VERSIONS))
    if interface not in INTERFACES:
        raise ConfigError("--kind", interface, " or ".join(INTERFACES))


def variant_tag(fmi: str = "2", interface: str = "cs") -> str:
    """The identifiers' mark of an FMI version and interface: "" for the default (FMI 2.0
    Co-Simulation), else ``fmi3``, ``fmi2me``, ``fmi3me``."""
    return "" if (fmi, interface) == ("2", "cs") else f"fmi{fmi}{'me' if interface == 'me' else ''}"


def _input(name: str, description: str, unit: str) -> Variable:
    """A controller input, bounded by the generated C's input limit (OMR_INPUT_LIMIT): a
    value beyond it is refused when it is set, not at the step."""
    return Variable(name, "input", description, unit, 0.0, minimum=-INPUT_LIMIT, maximum=INPUT_LIMIT)


def _pose_inputs(suffix: str, what: str) -> list[Variable]:
    units = ("m", "m", "rad")
    return [_input(f"{n}{suffix}", f"{what} {n}", u) for n, u in zip(("x", "y", "theta"), units)]


def pofc_spec(controller: ControllerSpec, count: int = 3, identifier: str = "omr_pofc", fmi: str = "2") -> FmuSpec:
    """The POFC controller FMU for ``count`` motors, sampled at T_s, outputs depending
    directly on inputs; ``identifier`` is its modelIdentifier (:func:`model_identifier`)."""
    variables = _pose_inputs("", "measured") + _pose_inputs("_d", "reference")
    inputs = tuple(v.name for v in variables)
    variables += [Variable(u, "output", f"voltage command of motor {u[1:]}", "V", depends=inputs,
                           initial_depends=inputs) for u in motor_names(count)]
    variables += [Variable(f"w_{n}", "output", f"disturbance estimate w1_hat, {n} channel", "V")
                  for n in ("x", "y", "theta")]
    variables += [Variable("T_s", "local", "sample time (baked into the controller)", "s", controller.T_s,
                           variability="constant")]
    return FmuSpec(identifier, "Passivity-based output-feedback controller (POFC) with GPI observer", "pofc",
                   tuple(variables), (_glue(fmi), "model_pofc.c"),
                   step_size=controller.T_s, fmi=fmi)


def rac_spec(controller: ControllerSpec, count: int = 3, identifier: str = "omr_rac", fmi: str = "2") -> FmuSpec:
    """The RAC baseline controller FMU (state feedback) for ``count`` motors."""
    variables = _pose_inputs("", "measured")
    variables += [_input(n, d, u) for n, u, d in (
        ("vx", "m/s", "measured x velocity"), ("vy", "m/s", "measured y velocity"),
        ("omega", "rad/s", "measured angular rate"))]
    variables += _pose_inputs("_d", "reference")
    variables += [_input(n, d, u) for n, u, d in (
        ("vx_d", "m/s", "reference x velocity"), ("vy_d", "m/s", "reference y velocity"),
        ("omega_d", "rad/s", "reference angular rate"), ("ax_d", "m/s2", "reference x acceleration"),
        ("ay_d", "m/s2", "reference y acceleration"), ("alpha_d", "rad/s2", "reference angular acceleration"))]
    inputs = tuple(v.name for v in variables)
    variables += [Variable(u, "output", f"voltage command of motor {u[1:]}", "V", depends=inputs,
                           initial_depends=inputs) for u in motor_names(count)]
    variables += [Variable("T_s", "local", "sample time", "s", controller.T_s, variability="constant")]
    return FmuSpec(identifier, "Resolved acceleration control (RAC) on the nominal model", "rac",
                   tuple(variables), (_glue(fmi), "model_rac.c"), step_size=controller.T_s, fmi=fmi)


def function_prefix(identifier: str) -> str:
    """The FMI 2.0 function prefix of an FMU for static linking: ``<modelIdentifier>_``
    (``FMI2_FUNCTION_PREFIX``; the shared object keeps the unprefixed names)."""
    return f"{identifier}_"


def model_identifier(kind: str, robot: RobotSpec, controller: ControllerSpec | None = None,
                     precision: str = "double", fmi: str = "2", interface: str = "cs") -> str:
    """The modelIdentifier of the ``kind`` FMU (``plant``, ``pofc`` or ``rac``) for FMI
    version ``fmi`` and ``interface``: see the module docstring. The plant's depends on
    ``robot`` only."""
    tag = variant_tag(fmi, interface)
    mark = f"{tag}_" if tag else ""
    if kind == "plant":
        blob = f"plant:{robot.digest()}" + (f":{tag}" if tag else "")
        return f"omr_plant_{mark}{hashlib.sha256(blob.encode()).hexdigest()[:8]}"
    if controller is None:
        raise ValueError(f"the {kind} FMU's identifier needs the controller")
    width = {"double": "f64", "single": "f32"}[precision]
    blob = f"{kind}:{robot.digest()}:{controller.digest()}:{precision}" + (f":{tag}" if tag else "")
    return f"omr_{kind}_{width}_{mark}{hashlib.sha256(blob.encode()).hexdigest()[:8]}"


def fmu_specs(robot: RobotSpec, controller: ControllerSpec, precision: str = "double", fmi: str = "2",
              interface: str = "cs") -> list[FmuSpec]:
    """The plant, POFC and RAC FMUs of ``robot`` and ``controller`` with controllers in
    ``precision``, for FMI version ``fmi`` (:data:`FMI_VERSIONS`); with ``interface``
    ``me`` (:data:`INTERFACES`) the Model Exchange plant alone. Raises
    :class:`~omr_codegen.errors.ConfigError` for another version or interface."""
    check_variant(fmi, interface)
    count = robot.wheel_count
    if interface == "me":
        return [plant_spec(robot, fmi, interface)]
    return [plant_spec(robot, fmi),
            pofc_spec(controller, count, model_identifier("pofc", robot, controller, precision, fmi), fmi),
            rac_spec(controller, count, model_identifier("rac", robot, controller, precision, fmi), fmi)]
