"""Robot and controller specs: load from TOML, validate, hash, print.

A spec is a frozen dataclass. Files are TOML in SI units, one key per quantity,
named like the paper's symbols. Validation is strict: every key present, every
number finite and in range, unknown keys refused by name (a typo must never fall
back silently to a default). Every problem raises :class:`ConfigError` naming the
file, the key, the value and what was expected.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import sys
import tomllib
from decimal import Decimal
from fractions import Fraction
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from omr_codegen.errors import ConfigError

DEFAULT_ROBOT = "robot.toml"
DEFAULT_CONTROLLER = "controller.toml"


# --------------------------------------------------------------------------- #
# Reading TOML
# --------------------------------------------------------------------------- #


def read_toml(path: str | Path | None, default: str, field: str = "file", *,
              exact: bool = False) -> tuple[dict[str, Any], str, str]:
    """Read a TOML file, or the packaged ``default`` when ``path`` is None.

    Returns ``(table, text, where)``; ``where`` names the file for messages. With
    ``exact``, decimals come back as :class:`decimal.Decimal`, the number as written.
    Raises :class:`ConfigError` for a missing file or malformed TOML (with the
    parser's line and column); ``field`` is the option that named the file.
    """
    if path is None:
        text = resources.files("omr_codegen.data").joinpath(default).read_text("utf-8")
        where = f"<built-in {default}>"
    elif str(path) == "":  # Path("") is ".", which would be reported as a directory
        raise ConfigError(field, "", f"a file name (leave {field} out for the built-in one)")
    else:
        p = Path(path)
        where = str(p)
        text = read_input_text(p, field, "TOML file")
    try:
        table = tomllib.loads(text, parse_float=Decimal if exact else float)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("TOML", str(exc), "well-formed TOML", where) from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise ConfigError("TOML", str(exc).split(";")[0], "numbers of at most 4300 digits", where) from None
    except RecursionError:
        raise ConfigError("TOML", "<nested too deeply>", "a spec file of tables and arrays a few levels deep",
                          where) from None
    return table, text, where


#: The controllers' three channels, the world-frame pose coordinates, in the order of
#: every per-channel gain (Lambda, K_d, omega_o, b_hat).
CHANNELS = ("x", "y", "theta")

#: The largest input magnitude the generated C accepts (OMR_INPUT_LIMIT in omr_status.h).
INPUT_LIMIT = 1e6

#: Largest input file read (a spec is a few hundred bytes; this bounds a device file).
MAX_INPUT_BYTES = 1 << 20

#: Highest GPI observer order anywhere (controller files and ``gains --order``).
MAX_OBSERVER_ORDER = 8

#: Magnitudes a robot parameter may take, SI units: wide enough for any robot, narrow
#: enough that every product the model forms stays finite and normal in double.
ROBOT_RANGE = (1e-12, 1e12)

#: Sample times accepted, s: from 1 us (beyond any motor-control loop) to 1 s.
T_S_RANGE = (1e-6, 1.0)


def read_input_text(p: Path, field: str, what: str = "file") -> str:
    """The UTF-8 text of the regular file ``p``, at most :data:`MAX_INPUT_BYTES`; a
    leading byte-order mark (which Windows editors write) is dropped.

    Raises :class:`ConfigError` naming ``field`` and the path for anything else: a
    missing file, a directory, a device or FIFO, a file too large, no permission,
    bytes that are not UTF-8, or any other ``OSError`` while reading.
    """
    try:
        if not p.exists():
            raise ConfigError(field, str(p), f"an existing {what}")
        if not p.is_file():
            raise ConfigError(field, str(p), f"a regular {what} (not a directory, device or pipe)")
        with open(p, "rb") as fh:
            data = fh.read(MAX_INPUT_BYTES + 1)
    except OSError as exc:
        raise ConfigError(field, str(p), f"a readable {what} ({exc.strerror or exc.__class__.__name__})") from None
    if len(data) > MAX_INPUT_BYTES:
        raise ConfigError(field, str(p), f"a {what} of at most {MAX_INPUT_BYTES >> 20} MiB")
    try:
        return data.decode("utf-8").removeprefix("\ufeff")
    except UnicodeDecodeError:
        raise ConfigError(field, str(p), f"a UTF-8 {what}") from None


class Written(str):
    """A number as the file wrote it (``1E-400``), for an error line: its ``repr`` is
    the text itself, so the line shows the number, not a string or a rounded double."""

    def __repr__(self) -> str:
        return str(self)


def as_written(raw: Any) -> Any:
    """``raw`` as an error line should show it: a decimal that a double holds (to its
    precision) as that double, one it does not (``1e1000``, ``1e-400``: a double would
    say ``inf`` or ``0.0``) as written, an integer of more than 20 digits by its length;
    anything else unchanged. Never builds an exact value, so it is cheap for any input."""
    if isinstance(raw, Decimal):
        if not raw.is_finite():
            return Written(str(raw))
        value = float(raw)
        if math.isfinite(value) and (raw.is_zero() or abs(value) >= sys.float_info.min):
            return value
        return Written(str(raw))
    if isinstance(raw, int) and not isinstance(raw, bool) and abs(raw) >= 10**20:
        return Written(f"<an integer of {len(str(abs(raw)))} digits>")
    return raw


def number(table: Mapping[str, Any], key: str, where: str, *, minimum: float = 0.0,
            strict: bool = True, prefix: str = "", maximum: float = math.inf) -> float:
    """Return ``table[key]`` as a finite float ``> minimum`` (``>=`` when not strict)
    and ``<= maximum``. Integers too large for a double and subnormal numbers (which
    lose precision and underflow downstream) are refused like any other bad value."""
    name = prefix + key
    if key not in table:
        raise ConfigError(name, "<missing>", "a required key", where)
    raw = table[key]
    shown = as_written(raw)
    if isinstance(raw, Decimal):
        raw = float(raw)
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConfigError(name, raw, "a number", where)
    bound = "" if minimum == -math.inf else (f" > {minimum:g}" if strict else f" >= {minimum:g}")
    if maximum != math.inf:
        bound += f" and <= {maximum:g}"
    try:
        value = float(raw)
    except OverflowError:
        raise ConfigError(name, shown, f"a finite number{bound}", where) from None
    if not math.isfinite(value):
        raise ConfigError(name, shown, f"a finite number{bound}", where)
    if value != 0.0 and abs(value) < sys.float_info.min:
        raise ConfigError(name, shown, f"a finite number{bound}, not subnormal", where)
    if ((value <= minimum) if strict else (value < minimum)) or value > maximum:
        raise ConfigError(name, shown, f"a finite number{bound}", where)
    return value


def _vector(table: Mapping[str, Any], key: str, where: str, *, strict: bool = True,
            prefix: str = "") -> tuple[float, float, float]:
    """Return ``table[key]`` as three finite floats (one per channel x, y, theta)."""
    name = prefix + key
    if key not in table:
        raise ConfigError(name, "<missing>", "a required key", where)
    value = table[key]
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(name, value, "an array of 3 numbers [x, y, theta]", where)
    items = {f"{i}]": v for i, v in enumerate(value)}
    return tuple(number(items, f"{i}]", where, strict=strict, prefix=f"{name}[") for i in range(3))  # type: ignore[return-value]


def toml_key(key: str) -> str:
    """``key`` as TOML writes it: bare (``heading_deg``) when it is a bare key, else a
    quoted basic string with every control character escaped (``"a\\nb"``), so an error
    line naming a hostile key stays one line and shows what the file holds."""
    if re.fullmatch(r"[A-Za-z0-9_-]+", key):
        return key
    return json.dumps(key)


def refuse_unknown(table: Mapping[str, Any], known: set[str], where: str, prefix: str = "") -> None:
    """Raise :class:`ConfigError` for the first key of ``table`` not in ``known``,
    naming it (``prefix`` + the key as TOML writes it, :func:`toml_key`)."""
    for key in table:
        if key not in known:
            raise ConfigError(prefix + toml_key(key), table[key], f"one of the known keys ({', '.join(sorted(known))})",
                              where)


def _digest(obj: Any) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


# --------------------------------------------------------------------------- #
# The robot
# --------------------------------------------------------------------------- #


#: Robot-file schemas: 1, the paper's layout from ``L_0``; 2 adds ``[[wheel]]`` tables.
ROBOT_SCHEMA = 2

#: Wheels a robot may have (a planar body needs three; more than eight is no robot
#: anyone builds, and bounds the derivation's work).
WHEEL_COUNT = (3, 8)

#: Magnitudes of wheel coordinates and angles accepted (m and degrees).
WHEEL_RANGE = 1e6

#: Largest roller angle accepted, degrees: mecanum wheels have 45; beyond 80 the
#: constraint's 1/cos(roller) makes the wheel Jacobian ill-conditioned (5.8 at 80,
#: 5.7e8 at 89.9999999) for no wheel anyone builds.
MAX_ROLLER_DEG = 80


#: Decimal places a wheel-geometry number may be written with: its exact value is a
#: fraction over at most 10^40 (1e-40 m or degree is far below any geometry).
EXACT_PLACES = 40


def exact_number(table: Mapping[str, Any], key: str, where: str, prefix: str, *,
                 low: float = -WHEEL_RANGE, high: float = WHEEL_RANGE, strict_low: bool = False,
                 strict_high: bool = False, expected: str = "") -> Fraction:
    """``table[key]`` as the exact rational it is written as (a decimal is its
    rational), finite and within ``[low, high]`` (open ends where ``strict_*``), with
    at most :data:`EXACT_PLACES` decimal places. Raises :class:`ConfigError` showing
    the value as written (:func:`as_written`); the work is bounded for any input."""
    name = prefix + key
    if key not in table:
        raise ConfigError(name, "<missing>", "a required key", where)
    raw = table[key]
    if isinstance(raw, bool) or not isinstance(raw, (int, Decimal, float)):
        raise ConfigError(name, raw, "a number", where)
    what = expected or f"a finite number from {low:g} to {high:g}"
    shown = as_written(raw)
    if isinstance(raw, Decimal) and not raw.is_finite():
        raise ConfigError(name, shown, what, where)
    if isinstance(raw, int) and abs(raw) > 10**20:
        raise ConfigError(name, shown, what, where)
    if isinstance(raw, Decimal) and not raw.is_zero():
        # The exact value of 1e-999999999 is a fraction with a billion-digit
        # denominator (and 1e999999999 a billion-digit integer): decide by the
        # exponent first, and build the fraction only for a number of bounded size.
        if raw.adjusted() > math.log10(max(abs(low), abs(high))) + 1:
            raise ConfigError(name, shown, what, where)
        if raw.as_tuple().exponent < -EXACT_PLACES:
            rough = float(raw)  # decides the range but for a hair's breadth at its ends
            inside = (rough > low if strict_low else rough >= low) and (rough < high if strict_high else rough <= high)
            raise ConfigError(name, shown, f"{what}, written with at most {EXACT_PLACES} decimal places" if inside
                              else what, where)
    value = Fraction(raw)
    if (value <= low if strict_low else value < low) or (value >= high if strict_high else value > high):
        raise ConfigError(name, shown, what, where)
    return value


def traction_direction(heading: Any, roller: Any, cos: Any, sin: Any, tan: Any) -> tuple[Any, Any]:
    """The body-frame direction a wheel's rolling constraint projects the contact
    velocity on, ``d + tan(roller) d_perp`` with ``d = (cos heading, sin heading)`` and
    ``d_perp`` that turned +90 degrees: the one statement of the convention, for floats
    (``math``), exact numbers (SymPy) and run-time parameters (CasADi) alike."""
    return cos(heading) - tan(roller) * sin(heading), sin(heading) + tan(roller) * cos(heading)


@dataclass(frozen=True)
class WheelSpec:
    """One wheel's mounting, as exact rationals (the numbers as written in the file).

    The contact point is polar (``angle_deg`` from body x, counter-clockwise, and
    ``distance`` from the centre, m) or Cartesian (``x``, ``y``, m); the other pair
    is None. ``heading_deg`` is the rolling direction, where the wheel pushes the
    robot when its motor turns forward with the rollers locked; ``roller_deg`` the
    angle from the rolling direction to the axis of the roller touching the floor,
    counter-clockwise seen from above (0 omni, +-45 mecanum).
    """

    heading_deg: Fraction
    roller_deg: Fraction = Fraction(0)
    angle_deg: Fraction | None = None
    distance: Fraction | None = None
    x: Fraction | None = None
    y: Fraction | None = None

    KEYS = ("angle_deg", "distance", "x", "y", "heading_deg", "roller_deg")

    @classmethod
    def from_table(cls, table: Any, where: str, prefix: str) -> "WheelSpec":
        """Validate one ``[[wheel]]`` table; raises :class:`ConfigError`."""
        if not isinstance(table, dict):
            raise ConfigError(prefix.rstrip("."), table, "a [[wheel]] table", where)
        refuse_unknown(table, set(cls.KEYS), where, prefix)
        polar, cartesian = {"angle_deg", "distance"} & table.keys(), {"x", "y"} & table.keys()
        if polar and cartesian:
            raise ConfigError(prefix + sorted(cartesian)[0], table[sorted(cartesian)[0]],
                              "either angle_deg and distance or x and y, not both", where)
        low, high = ROBOT_RANGE
        position: dict[str, Fraction] = {}
        if cartesian:
            position = {k: exact_number(table, k, where, prefix) for k in ("x", "y")}
        else:
            position = {"angle_deg": exact_number(table, "angle_deg", where, prefix),
                        "distance": exact_number(table, "distance", where, prefix, low=low, high=high,
                                                 expected=f"a distance > 0 of at least {low:g} m")}
        roller = (exact_number(table, "roller_deg", where, prefix, low=-MAX_ROLLER_DEG, high=MAX_ROLLER_DEG,
                               expected=f"an angle from -{MAX_ROLLER_DEG:g} to {MAX_ROLLER_DEG:g} degrees (toward "
                               "+-90 the roller axis turns into the rolling direction and the wheel's traction "
                               "vanishes: at +-90 it has none)")
                  if "roller_deg" in table else Fraction(0))
        return cls(heading_deg=exact_number(table, "heading_deg", where, prefix), roller_deg=roller, **position)

    def position(self) -> tuple[float, float]:
        """The contact point ``(x, y)``, m, as doubles."""
        if self.x is not None:
            return float(self.x), float(self.y)
        a = math.radians(float(self.angle_deg))
        return float(self.distance) * math.cos(a), float(self.distance) * math.sin(a)

    def traction(self) -> tuple[float, float]:
        """``d + tan(roller) d_perp`` (body frame) as doubles."""
        h, rho = math.radians(float(self.heading_deg)), math.radians(float(self.roller_deg))
        return traction_direction(h, rho, math.cos, math.sin, math.tan)

    def as_dict(self) -> dict[str, str]:
        """The wheel's keys as written, exact (``"24/125"``), for JSON and digests."""
        return {k: str(getattr(self, k)) for k in self.KEYS if getattr(self, k) is not None}


def check_layout(wheels: tuple[WheelSpec, ...], where: str) -> None:
    """Refuse a layout the robot cannot be driven with: its wheel Jacobian
    ``J_i = t_i^T [I, (-y_i, x_i)]`` (body frame) must have rank 3."""
    import numpy as np

    points = [w.position() for w in wheels]
    # The moment arm in units of the largest contact distance, and each row scaled to unit
    # length (neither changes the rank), so the rank test compares like with like and a
    # float's sin(pi) = 1e-16 stays the zero it stands for.
    reach = max((np.hypot(x, y) for x, y in points), default=1.0) or 1.0
    rows = []
    for (x, y), (tx, ty) in zip(points, (w.traction() for w in wheels)):
        row = np.array([tx, ty, (tx * -y + ty * x) / reach])
        rows.append(row / np.linalg.norm(row))
    J = np.array(rows)
    sv = np.linalg.svd(J, compute_uv=False)
    rank = int((sv > 1e-9 * sv[0]).sum())
    if rank == 3:
        return
    names = f"wheel[1..{len(wheels)}]"
    directions = np.linalg.matrix_rank(J[:, :2], tol=1e-9)
    if directions < 2:
        why = "every wheel drives along one direction, so the robot cannot move across it"
    elif np.abs(J[:, 2]).max() <= 1e-9:
        why = "every wheel's rolling direction passes through the centre, so the robot cannot turn"
    else:
        why = "the wheels' constraints leave one motion of the body undriven"
    raise ConfigError(names, f"wheel Jacobian of rank {rank}", f"rank 3: {why}", where)


@dataclass(frozen=True)
class RobotSpec:
    """Physical parameters of the robot, SI units, and its wheel layout.

    Field names are the paper's symbols (Table 1, section 4.1). ``wheels`` holds the
    ``[[wheel]]`` tables; without them (``wheels`` None) the robot has the paper's
    three-wheel layout at distance ``L_0``.
    """

    m: float = field(metadata={"unit": "kg", "doc": "robot mass"})
    I_v: float = field(metadata={"unit": "kg m^2", "doc": "robot moment of inertia about the mass centre"})
    r: float = field(metadata={"unit": "m", "doc": "wheel radius"})
    I_0: float = field(metadata={"unit": "kg m^2", "doc": "motor, gear and wheel inertia at the motor shaft"})
    k_t: float = field(metadata={"unit": "N m/A", "doc": "motor torque constant"})
    k_b: float = field(metadata={"unit": "V s/rad", "doc": "motor back-EMF constant"})
    n: float = field(metadata={"unit": "1", "doc": "gear reduction ratio"})
    b_0: float = field(metadata={"unit": "N m s/rad", "doc": "viscous friction at the motor shaft"})
    R_a: float = field(metadata={"unit": "ohm", "doc": "armature resistance"})
    L_0: float | None = field(default=None, metadata={"unit": "m", "doc": "average contact radius (paper layout)"})
    wheels: tuple[WheelSpec, ...] | None = field(default=None, metadata={"unit": "", "doc": "wheel layout"})

    @classmethod
    def names(cls) -> list[str]:
        """The paper's parameter names, in its order (the shared ones and ``L_0``)."""
        shared = cls.shared_names()
        return shared[:3] + ["L_0"] + shared[3:]

    @classmethod
    def shared_names(cls) -> list[str]:
        """The body and drive-train parameters every robot file has (not ``L_0``)."""
        return [f.name for f in dataclasses.fields(cls) if f.name not in ("L_0", "wheels")]

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "") -> "RobotSpec":
        """Validate a parsed TOML table (decimals as :class:`Decimal` or floats);
        raises :class:`ConfigError`."""
        refuse_unknown(table, {*cls.names(), "schema", "wheel"}, where)
        schema = table.get("schema", 2 if "wheel" in table else 1)
        if isinstance(schema, bool) or not isinstance(schema, int) or schema not in (1, ROBOT_SCHEMA):
            raise ConfigError("schema", schema, f"1 (the paper's layout from L_0) or {ROBOT_SCHEMA} "
                              "(optional [[wheel]] tables)", where)
        low, high = ROBOT_RANGE
        values: dict[str, Any] = {}
        names = cls.shared_names() if "wheel" in table else cls.names()
        if "wheel" in table and "L_0" in table:
            raise ConfigError("L_0", table["L_0"], "no L_0 beside [[wheel]] tables (L_0 means the paper's "
                              "layout; give that as wheel tables or drop them)", where)
        for name in names:
            value = number(table, name, where, maximum=high)
            if value < low:
                raise ConfigError(name, value, f"a number > 0 of at least {low:g} (SI units)", where)
            values[name] = value
        if "wheel" in table:
            if schema == 1:
                raise ConfigError("schema", schema, f"{ROBOT_SCHEMA} for a file with [[wheel]] tables", where)
            tables = table["wheel"]
            if not isinstance(tables, list) or not WHEEL_COUNT[0] <= len(tables) <= WHEEL_COUNT[1]:
                count = len(tables) if isinstance(tables, list) else tables
                raise ConfigError("wheel", f"{count} [[wheel]] tables" if isinstance(tables, list) else count,
                                  f"{WHEEL_COUNT[0]} to {WHEEL_COUNT[1]} [[wheel]] tables (a body moving in the "
                                  "plane has three degrees of freedom)", where)
            wheels = tuple(WheelSpec.from_table(t, where, f"wheel[{i}].") for i, t in enumerate(tables, start=1))
            check_layout(wheels, where)
            values["wheels"] = wheels
        return cls(**values)

    @property
    def wheel_count(self) -> int:
        """How many wheels (and motors) the robot has."""
        return 3 if self.wheels is None else len(self.wheels)

    def layout(self) -> tuple[WheelSpec, ...]:
        """The wheel tables; for the paper's layout, the three wheels it means:
        contact points at 30, 150 and 270 degrees at ``L_0``, headings 90 degrees ahead."""
        if self.wheels is not None:
            return self.wheels
        L_0 = Fraction(self.L_0)
        return tuple(WheelSpec(heading_deg=Fraction(a + 90), angle_deg=Fraction(a), distance=L_0) for a in (30, 150, 270))

    def parameters(self) -> dict[str, float]:
        """The scalar parameters by name: the shared ones, and ``L_0`` in the paper's form."""
        return {name: getattr(self, name) for name in self.names() if getattr(self, name) is not None}

    def as_dict(self) -> dict[str, Any]:
        """Every value: :meth:`parameters`, and ``wheel`` (exact strings) when the file has tables."""
        out: dict[str, Any] = self.parameters()
        if self.wheels is not None:
            out["wheel"] = [w.as_dict() for w in self.wheels]
        return out

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the values."""
        return _digest(self.as_dict())


def plant_start_values(robot: RobotSpec) -> dict[str, float]:
    """The plant kernel's parameters (:func:`omr_codegen.lower.plant_parameters`) at
    ``robot``'s values: the shared parameters and each wheel's geometry (the paper's
    layout from ``L_0``), in SI units and radians."""
    out: dict[str, float] = {name: getattr(robot, name) for name in RobotSpec.shared_names()}
    for i, w in enumerate(robot.layout(), start=1):
        x, y = w.position()
        out.update({f"wheel{i}_x": x, f"wheel{i}_y": y, f"wheel{i}_heading": math.radians(float(w.heading_deg)),
                    f"wheel{i}_roller": math.radians(float(w.roller_deg))})
    return out


#: The built-in robots ``omr-codegen robot --example NAME`` prints, by name: packaged files.
EXAMPLE_ROBOTS = {"paper": DEFAULT_ROBOT, "ssl": "examples/ssl.toml", "mecanum": "examples/mecanum.toml"}


def example_robot_text(name: str) -> str:
    """The text of the built-in robot ``name`` (:data:`EXAMPLE_ROBOTS`), validated."""
    table, text, where = read_toml(None, EXAMPLE_ROBOTS[name], "--example", exact=True)
    RobotSpec.from_table(table, where)
    return text


def load_robot(path: str | Path | None = None) -> RobotSpec:
    """Load and validate a robot file; ``None`` gives the paper's prototype."""
    table, _, where = read_toml(path, DEFAULT_ROBOT, "--robot", exact=True)
    return RobotSpec.from_table(table, where)


def is_paper_robot(robot: RobotSpec) -> bool:
    """Whether ``robot`` is the built-in paper robot, by its values (wherever it was read from)."""
    return robot.as_dict() == load_robot().as_dict()


def robot_text(path: str | Path | None = None) -> str:
    """The text of a robot file after validating it (the built-in one by default)."""
    table, text, where = read_toml(path, DEFAULT_ROBOT, "--robot", exact=True)
    RobotSpec.from_table(table, where)
    return text


# --------------------------------------------------------------------------- #
# The controllers
# --------------------------------------------------------------------------- #

Vec3 = tuple[float, float, float]


#: The rules for the input gain b_hat the POFC observer and law assume (docs/paper-decisions.md
#: section 10): "paper" is eq. 8's M = I (b_hat = 1), "matched" the plant's tau -> qddot gain at
#: the observer bandwidth, "centred" the geometric centre of the closed loop's stable window
#: (:mod:`omr_codegen.design`). A controller file may also give the three numbers.
INPUT_GAIN_RULES = ("paper", "matched", "centred")

#: The units of b_hat per channel: eq. 1's M^-1 (tau_x, tau_y in V, tau_theta in V m).
INPUT_GAIN_UNITS = ("m/(V s^2)", "m/(V s^2)", "rad/(V m s^2)")

#: The input gains the paper's eq. 8 assumes: M = I in eq. 1's volts.
PAPER_INPUT_GAIN = (1.0, 1.0, 1.0)


@dataclass(frozen=True)
class PofcGains:
    """POFC gains (eqs. 9-12); arrays are per channel [x, y, theta].

    ``input_gain`` is the controller file's value: a rule of :data:`INPUT_GAIN_RULES` or
    three numbers. ``b_hat`` is the input gain the observer and the law use, per channel
    (:data:`INPUT_GAIN_UNITS`): known from the file for "paper" (1, 1, 1) and for numbers,
    and None for "matched" and "centred" until :func:`omr_codegen.design.resolve_controller`
    computes it from the robot's model. ``K_d`` is the sliding variable's rate (1/s): the law
    is ``tau = (-K_d s_hat - w1_hat) / b_hat``, so with "paper" it is the paper's K_d.
    """

    order: int
    Lambda: Vec3
    K_d: Vec3
    omega_o: Vec3
    input_gain: "str | Vec3" = "paper"
    b_hat: "Vec3 | None" = PAPER_INPUT_GAIN

    @property
    def resolved(self) -> bool:
        """Whether ``b_hat`` is known (the gains can be lowered)."""
        return self.b_hat is not None

    def rule(self) -> str:
        """The input gain's rule as a word: one of :data:`INPUT_GAIN_RULES`, or "given"."""
        return self.input_gain if isinstance(self.input_gain, str) else "given"


def _input_gain(table: Mapping[str, Any], where: str) -> tuple["str | Vec3", "Vec3 | None"]:
    """``[pofc] input_gain`` (default "paper") as ``(input_gain, b_hat)``: a rule of
    :data:`INPUT_GAIN_RULES` (b_hat (1, 1, 1) for "paper", None for the rules that need the
    model) or three numbers in the robot file's range. Raises :class:`ConfigError`."""
    raw = table.get("input_gain", "paper")
    expected = ('"paper", "matched", "centred", or [b_x, b_y, b_theta], each from '
                f"{ROBOT_RANGE[0]:g} to {ROBOT_RANGE[1]:g} "
                f"({', '.join(INPUT_GAIN_UNITS[1:])}: eq. 1's M^-1)")
    if isinstance(raw, str):
        if raw not in INPUT_GAIN_RULES:
            raise ConfigError("pofc.input_gain", raw, expected, where)
        return raw, (PAPER_INPUT_GAIN if raw == "paper" else None)
    if not isinstance(raw, list) or len(raw) != 3:
        raise ConfigError("pofc.input_gain", raw, expected, where)
    values = []
    for i, v in enumerate(raw):
        number_ = float(v) if isinstance(v, (int, float, Decimal)) and not isinstance(v, bool) else math.nan
        if not (math.isfinite(number_) and ROBOT_RANGE[0] <= number_ <= ROBOT_RANGE[1]):
            raise ConfigError(f"pofc.input_gain[{i}]", v, expected, where)
        values.append(number_)
    return tuple(values), tuple(values)  # type: ignore[return-value]


@dataclass(frozen=True)
class RacGains:
    """Resolved acceleration control gains (ref. [2], eq. 25)."""

    K_p: Vec3
    K_d: Vec3


@dataclass(frozen=True)
class ControllerSpec:
    """Sampling, saturation and both controllers' gains."""

    T_s: float
    u_max: float
    pofc: PofcGains
    rac: RacGains

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "") -> "ControllerSpec":
        """Validate a parsed TOML table; raises :class:`ConfigError`."""
        refuse_unknown(table, {"T_s", "u_max", "pofc", "rac"}, where)
        T_s = number(table, "T_s", where, minimum=T_S_RANGE[0], strict=False, maximum=T_S_RANGE[1])
        u_max = number(table, "u_max", where)
        for section in ("pofc", "rac"):
            if not isinstance(table.get(section), dict):
                raise ConfigError(f"[{section}]", table.get(section, "<missing>"), "a table", where)
        p, r = table["pofc"], table["rac"]
        refuse_unknown(p, {"order", "Lambda", "K_d", "omega_o", "input_gain"}, where, "pofc.")
        refuse_unknown(r, {"K_p", "K_d"}, where, "rac.")
        order = p.get("order", "<missing>")
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= MAX_OBSERVER_ORDER:
            raise ConfigError("pofc.order", order, f"an integer observer order from 1 to {MAX_OBSERVER_ORDER}", where)
        input_gain, b_hat = _input_gain(p, where)
        return cls(
            T_s=T_s,
            u_max=u_max,
            pofc=PofcGains(
                order=order,
                Lambda=_vector(p, "Lambda", where, prefix="pofc."),
                K_d=_vector(p, "K_d", where, strict=False, prefix="pofc."),
                omega_o=_vector(p, "omega_o", where, prefix="pofc."),
                input_gain=input_gain,
                b_hat=b_hat,
            ),
            rac=RacGains(K_p=_vector(r, "K_p", where, prefix="rac."), K_d=_vector(r, "K_d", where, prefix="rac.")),
        )

    def as_dict(self) -> dict[str, Any]:
        """Every value, in the controller file's form (``from_table`` reads it back), and
        ``pofc.b_hat`` where the file's rule does not give it alone ("matched" and
        "centred" once resolved); the digest is over this."""
        out = dataclasses.asdict(self)
        pofc = out["pofc"]
        if isinstance(self.pofc.input_gain, tuple):
            pofc["input_gain"] = list(self.pofc.input_gain)
        if self.pofc.input_gain == "paper" or isinstance(self.pofc.input_gain, tuple) or self.pofc.b_hat is None:
            del pofc["b_hat"]
        return out

    def digest(self) -> str:
        return _digest(self.as_dict())

    @property
    def resolved(self) -> bool:
        """Whether the POFC input gain is known (see :class:`PofcGains`)."""
        return self.pofc.resolved

    def with_pofc(self, **changes: Any) -> "ControllerSpec":
        """A copy with some POFC gains replaced (e.g. ``K_d=(0, 0, 0)``)."""
        return dataclasses.replace(self, pofc=dataclasses.replace(self.pofc, **changes))


def load_controller(path: str | Path | None = None) -> ControllerSpec:
    """Load and validate a controller file; ``None`` gives the paper's gains."""
    table, _, where = read_toml(path, DEFAULT_CONTROLLER, "--controller-config")
    return ControllerSpec.from_table(table, where)


def inputs_digest(robot: RobotSpec, controller: ControllerSpec | None = None) -> str:
    """The hash of everything that shapes generated files (robot + controller)."""
    payload: dict[str, Any] = {"robot": robot.as_dict()}
    if controller is not None:
        payload["controller"] = controller.as_dict()
    return _digest(payload)
