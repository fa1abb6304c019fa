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
import sys
import tomllib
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


def read_toml(path: str | Path | None, default: str, field: str = "file") -> tuple[dict[str, Any], str, str]:
    """Read a TOML file, or the packaged ``default`` when ``path`` is None.

    Returns ``(table, text, where)``; ``where`` names the file for messages.
    Raises :class:`ConfigError` for a missing file or malformed TOML (with the
    parser's line and column); ``field`` is the option that named the file.
    """
    if path is None:
        text = resources.files("omr_codegen.data").joinpath(default).read_text("utf-8")
        where = f"<built-in {default}>"
    else:
        p = Path(path)
        where = str(p)
        text = read_input_text(p, field, "TOML file")
    try:
        table = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError("TOML", str(exc), "well-formed TOML", where) from None
    except ValueError as exc:  # an integer beyond Python's 4300-digit conversion limit
        raise ConfigError("TOML", str(exc).split(";")[0], "numbers of at most 4300 digits", where) from None
    except RecursionError:
        raise ConfigError("TOML", "<nested too deeply>", "a spec file of tables and arrays a few levels deep",
                          where) from None
    return table, text, where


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
    """The UTF-8 text of the regular file ``p``, at most :data:`MAX_INPUT_BYTES`.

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
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(field, str(p), f"a UTF-8 {what}") from None


def number(table: Mapping[str, Any], key: str, where: str, *, minimum: float = 0.0,
            strict: bool = True, prefix: str = "", maximum: float = math.inf) -> float:
    """Return ``table[key]`` as a finite float ``> minimum`` (``>=`` when not strict)
    and ``<= maximum``. Integers too large for a double and subnormal numbers (which
    lose precision and underflow downstream) are refused like any other bad value."""
    name = prefix + key
    if key not in table:
        raise ConfigError(name, "<missing>", "a required key", where)
    raw = table[key]
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ConfigError(name, raw, "a number", where)
    bound = "" if minimum == -math.inf else (f" > {minimum:g}" if strict else f" >= {minimum:g}")
    if maximum != math.inf:
        bound += f" and <= {maximum:g}"
    shown = float(raw) if isinstance(raw, float) or abs(raw) < 10**20 else f"<an integer of {len(str(abs(raw)))} digits>"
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


def refuse_unknown(table: Mapping[str, Any], known: set[str], where: str, prefix: str = "") -> None:
    for key in table:
        if key not in known:
            raise ConfigError(prefix + key, table[key], f"one of the known keys ({', '.join(sorted(known))})", where)


def _digest(obj: Any) -> str:
    blob = json.dumps(obj, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


# --------------------------------------------------------------------------- #
# The robot
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class RobotSpec:
    """Physical parameters of the three-wheeled omnidirectional robot, SI units.

    Field names are the paper's symbols (Table 1, section 4.1).
    """

    m: float = field(metadata={"unit": "kg", "doc": "robot mass"})
    I_v: float = field(metadata={"unit": "kg m^2", "doc": "robot moment of inertia about the mass centre"})
    r: float = field(metadata={"unit": "m", "doc": "wheel radius"})
    L_0: float = field(metadata={"unit": "m", "doc": "average contact radius"})
    I_0: float = field(metadata={"unit": "kg m^2", "doc": "motor, gear and wheel inertia at the motor shaft"})
    k_t: float = field(metadata={"unit": "N m/A", "doc": "motor torque constant"})
    k_b: float = field(metadata={"unit": "V s/rad", "doc": "motor back-EMF constant"})
    n: float = field(metadata={"unit": "1", "doc": "gear reduction ratio"})
    b_0: float = field(metadata={"unit": "N m s/rad", "doc": "viscous friction at the motor shaft"})
    R_a: float = field(metadata={"unit": "ohm", "doc": "armature resistance"})

    @classmethod
    def names(cls) -> list[str]:
        """The parameter names, in the paper's order."""
        return [f.name for f in dataclasses.fields(cls)]

    @classmethod
    def from_table(cls, table: Mapping[str, Any], where: str = "") -> "RobotSpec":
        """Validate a parsed TOML table; raises :class:`ConfigError`."""
        refuse_unknown(table, set(cls.names()), where)
        low, high = ROBOT_RANGE
        values = {}
        for name in cls.names():
            value = number(table, name, where, maximum=high)
            if value < low:
                raise ConfigError(name, value, f"a number > 0 of at least {low:g} (SI units)", where)
            values[name] = value
        return cls(**values)

    def as_dict(self) -> dict[str, float]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        """SHA-256 of the canonical JSON of the values."""
        return _digest(self.as_dict())


def load_robot(path: str | Path | None = None) -> RobotSpec:
    """Load and validate a robot file; ``None`` gives the paper's prototype."""
    table, _, where = read_toml(path, DEFAULT_ROBOT, "--robot")
    return RobotSpec.from_table(table, where)


def robot_text(path: str | Path | None = None) -> str:
    """The text of a robot file after validating it (the built-in one by default)."""
    table, text, where = read_toml(path, DEFAULT_ROBOT, "--robot")
    RobotSpec.from_table(table, where)
    return text


# --------------------------------------------------------------------------- #
# The controllers
# --------------------------------------------------------------------------- #

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class PofcGains:
    """POFC gains (eqs. 9-12); arrays are per channel [x, y, theta]."""

    order: int
    Lambda: Vec3
    K_d: Vec3
    omega_o: Vec3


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
        refuse_unknown(p, {"order", "Lambda", "K_d", "omega_o"}, where, "pofc.")
        refuse_unknown(r, {"K_p", "K_d"}, where, "rac.")
        order = p.get("order", "<missing>")
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= MAX_OBSERVER_ORDER:
            raise ConfigError("pofc.order", order, f"an integer observer order from 1 to {MAX_OBSERVER_ORDER}", where)
        return cls(
            T_s=T_s,
            u_max=u_max,
            pofc=PofcGains(
                order=order,
                Lambda=_vector(p, "Lambda", where, prefix="pofc."),
                K_d=_vector(p, "K_d", where, strict=False, prefix="pofc."),
                omega_o=_vector(p, "omega_o", where, prefix="pofc."),
            ),
            rac=RacGains(K_p=_vector(r, "K_p", where, prefix="rac."), K_d=_vector(r, "K_d", where, prefix="rac.")),
        )

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def digest(self) -> str:
        return _digest(self.as_dict())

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
