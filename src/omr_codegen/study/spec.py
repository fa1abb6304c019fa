"""The study file and its distributions: :func:`load_study` reads and validates a study
file (TOML) into a :class:`StudySpec`.

A study file names the scenario, the controllers (and optionally several POFC gain
sets, ``[pofc_gains.NAME]``, and RAC gain sets, ``[rac_gains.NAME]``), the nominal
robot the controllers are built from (without ``controller_config``: the paper's gains
for the paper's robot, gains designed for it for any other,
:func:`omr_codegen.pipeline.default_controller`), the
plant's true robot (``[mismatch]``: a second robot file and per-parameter factors),
distributions over any parameter of the plant FMU or sampled sensing option, the
number of samples, the sampler and its seed, and the stated accuracy. Besides the
plant's own parameters, ``[parameters.wheel<i>_distance]`` draws wheel i's
contact-point distance from the centre (m), which moves ``wheel<i>_x`` and
``wheel<i>_y`` together along the ray through the true robot's contact point (its
polar angle kept); ``[parameters.wheel_distance]`` gives every wheel its own
independent draw of one distribution. ``[parameters.NAME] same_as = "OTHER"`` ties
NAME to OTHER's draw (the same drawn number: with ``relative = true`` on OTHER, the
same factor on NAME's own base value, else the same value); a tie is recorded with
the sample but is not a design dimension (nor a parameter of the sensitivity
analysis).

Every problem is one :class:`ConfigError` naming the key. A bare name (no path
separator, no ``.toml`` ending) is a shipped study (``data/studies/NAME.toml``,
:func:`shipped_studies`); anything else is a file. File names inside a study file
are relative to it.

This module imports nothing else of the package: :mod:`.design` draws the samples
from a :class:`StudySpec`, :mod:`.worker` runs them, :mod:`.store` keeps the
results, :mod:`.analysis` reads them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from omr_codegen import __version__
from omr_codegen.errors import ConfigError
from omr_codegen.scenarios import SHIPPED, Scenario, check_sampling, file_or_name, load_scenario, names_a_file
from omr_codegen.sensing import SAMPLED_KEYS
from omr_codegen.spec import ControllerSpec, RobotSpec, load_controller, load_robot, number, plant_start_values, \
    read_toml, refuse_unknown, WHEEL_RANGE

__all__ = ["ParameterRange", "plant_parameter_ranges", "Distribution", "Tie", "Accuracy", "StudySpec",
           "load_study", "shipped_studies", "wheel_of_distance", "contact_point", "index_columns",
           "RESULT_KEYS", "INDICES", "MAX_STUDY_SAMPLES", "SAMPLERS", "DISTRIBUTIONS", "EVERY_WHEEL_DISTANCE"]

#: Most samples a study may have (the design is held in memory: 8 bytes per value).
MAX_STUDY_SAMPLES = 1_000_000

SAMPLERS = ("sobol", "lhs")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma")}
INDICES = ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta")

#: The columns every result row has besides the sampled values (``p.NAME``) and the
#: indices (``INDEX@WINDOW``).
RESULT_KEYS = ("sample", "run", "controller", "gain_set", "status", "message", "saturation")

_TOP = {"samples", "seed", "sampler", "scenario", "payload", "controllers", "robot", "controller_config",
        "rac_velocity", "accuracy", "mismatch", "pofc_gains", "rac_gains", "parameters", "sensing", "uncertainty"}
_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,31}")


# --------------------------------------------------------------------------- #
# The study file
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class ParameterRange:
    """What the plant FMU accepts for a parameter: ``minimum`` (exclusive when
    ``strict``; None: unbounded) and ``maximum``, from the plant's FMU spec."""

    minimum: float | None
    strict: bool
    maximum: float | None

    def holds(self, value: float) -> bool:
        if self.minimum is not None and (value <= self.minimum if self.strict else value < self.minimum):
            return False
        return self.maximum is None or value <= self.maximum

    def text(self) -> str:
        parts = []
        if self.minimum is not None:
            parts.append(f"{'>' if self.strict else '>='} {self.minimum:g}")
        if self.maximum is not None:
            parts.append(f"<= {self.maximum:g}")
        return " and ".join(parts) or "any finite value"


def plant_parameter_ranges(robot: RobotSpec) -> dict[str, ParameterRange]:
    """Every parameter of the plant FMU (read from its spec, the one source of its
    ``modelDescription.xml``), with the range the FMU accepts, by name."""
    from omr_codegen.fmu import plant_spec

    return {v.name: ParameterRange(v.minimum, False, v.maximum)
            for v in plant_spec(robot).variables if v.causality == "parameter"}


@dataclass(frozen=True)
class Distribution:
    """The distribution of one plant parameter.

    ``kind`` is ``uniform`` (``a, b`` = low, high), ``normal`` (mean, std) or
    ``lognormal`` (median, sigma of the logarithm); ``normal`` and ``lognormal`` are
    truncated to ``[low, high]`` (infinite: not truncated). With ``relative`` the
    drawn number is a factor on the parameter's base value (the plant's true robot or
    the scenario's value), else the value itself.
    """

    name: str
    kind: str
    a: float
    b: float
    low: float
    high: float
    relative: bool
    base: float

    def values(self, u: np.ndarray) -> np.ndarray:
        """The parameter's values at the unit-cube coordinates ``u`` (inverse CDF)."""
        from scipy.stats import norm

        u = np.asarray(u, dtype=float)
        if self.kind == "uniform":
            x = self.a + u * (self.b - self.a)
        else:
            mu, sd = (self.a, self.b) if self.kind == "normal" else (math.log(self.a), self.b)
            to = (lambda v: v) if self.kind == "normal" else (lambda v: math.log(v) if v > 0 else -math.inf)
            lo, hi = norm.cdf((to(self.low) - mu) / sd), norm.cdf((to(self.high) - mu) / sd)
            z = mu + sd * norm.ppf(lo + u * (hi - lo))
            x = z if self.kind == "normal" else np.exp(z)
            x = np.clip(x, self.low, self.high)  # the last ulp of the inverse CDF
        return x * self.base if self.relative else x

    def support(self) -> tuple[float, float]:
        """The smallest and largest value the parameter can take."""
        lo, hi = (self.a, self.b) if self.kind == "uniform" else (self.low, self.high)
        if self.kind == "lognormal":  # positive: unbounded below means just above 0
            lo = max(lo, sys.float_info.min)
        if self.relative:
            lo, hi = sorted((lo * self.base, hi * self.base))
        return lo, hi

    def describe(self) -> str:
        args = DISTRIBUTIONS[self.kind]
        text = f"{self.kind}({args[0]} = {self.a:g}, {args[1]} = {self.b:g}"
        if self.kind != "uniform" and (math.isfinite(self.low) or math.isfinite(self.high)):
            text += f", in [{self.low:g}, {self.high:g}]"
        text += ")"
        return f"{text} x {self.base:g}" if self.relative else text


@dataclass(frozen=True)
class Tie:
    """A parameter that takes another's draw instead of its own (``same_as``): the
    same drawn number as ``target``, so with a relative target the same factor on this
    parameter's own ``base`` value, else the same value. Not a design dimension."""

    name: str
    target: str
    base: float

    def follow(self, target: Distribution) -> Distribution:
        """``target``'s distribution, giving this parameter's values at the same
        unit-cube coordinates."""
        return dataclasses.replace(target, name=self.name, base=self.base)

    def describe(self, target: Distribution) -> str:
        """What the summary says of this tie to ``target``."""
        how = f"the same factor on {self.base:g}" if target.relative else "the same value"
        return f"{target.name}'s draw ({how})"


#: A wheel's contact-point distance from the robot's centre (m): a parameter of the
#: study, not of the plant FMU; it sets ``wheel<i>_x`` and ``wheel<i>_y`` together.
_WHEEL_DISTANCE = re.compile(r"wheel(\d+)_distance")

#: The shorthand that gives every wheel its own ``wheel<i>_distance`` draw.
EVERY_WHEEL_DISTANCE = "wheel_distance"


def wheel_of_distance(name: str) -> int | None:
    """The wheel index of a ``wheel<i>_distance`` name, else None."""
    m = _WHEEL_DISTANCE.fullmatch(name)
    return int(m.group(1)) if m else None


def contact_point(plant: Mapping[str, float], wheel: int, distance: float) -> tuple[float, float]:
    """``(wheel<i>_x, wheel<i>_y)`` at ``distance`` from the centre, on the ray through
    that wheel's contact point in ``plant`` (the plant's true robot): its polar angle
    is kept, and at the true distance the point is the true one, bit for bit."""
    x, y = plant[f"wheel{wheel}_x"], plant[f"wheel{wheel}_y"]
    scale = distance / math.hypot(x, y)
    return x * scale, y * scale


@dataclass(frozen=True)
class Accuracy:
    """The stated accuracy: ``index`` over ``window`` below ``below`` (SI units)."""

    index: str
    window: str
    below: float

    @property
    def column(self) -> str:
        return f"{self.index}@{self.window}"


@dataclass(frozen=True)
class StudySpec:
    """A validated study file (see the module docstring and ``data/studies/*.toml``)."""

    where: str
    text: str
    file_sha256: str
    samples: int
    seed: int
    sampler: str
    scenario: Scenario
    payload: bool
    controllers: tuple[str, ...]
    rac_velocity: str
    robot: RobotSpec
    controller: ControllerSpec
    gain_sets: tuple[tuple[str, ControllerSpec], ...]
    plant_base: dict[str, float]
    distributions: tuple[Distribution, ...]
    accuracy: Accuracy
    ties: tuple[Tie, ...] = ()
    #: RAC's gain sets (``[rac_gains.NAME]``; without: the controller's own, "base").
    rac_gain_sets: tuple[tuple[str, ControllerSpec], ...] = ()
    #: Where the controller's gains come from, in words (the summary says it).
    controller_source: str = "the controller file"
    #: ``[uncertainty] identified``: the sidecar whose estimates are the plant's base
    #: and whose covariance the estimated parameters are drawn from, jointly
    #: (:class:`~omr_codegen.identified.IdentifiedUncertainty`; None without one).
    identified: Any = None

    @property
    def identified_names(self) -> tuple[str, ...]:
        """The parameters drawn from the identified covariance (recorded after the ties)."""
        return tuple(self.identified.names) if self.identified is not None else ()

    @property
    def rac_sets(self) -> tuple[tuple[str, ControllerSpec], ...]:
        """RAC's gain sets: ``rac_gain_sets``, or the controller's own as "base"."""
        return self.rac_gain_sets or (("base", self.controller),)

    def rac_controller(self, gain_set: str) -> ControllerSpec:
        """The controller of the RAC run with ``gain_set`` ("" for the single one)."""
        return dict(self.rac_sets)[gain_set] if gain_set else self.rac_sets[0][1]

    def role(self, controller: str, gain_set: str) -> str:
        """The FMU role a run of ``controller`` with ``gain_set`` uses: ``pofc:NAME``;
        ``rac`` for a single RAC gain set, else ``rac:NAME``."""
        if controller == "rac" and len(self.rac_sets) == 1:
            return "rac"
        return f"{controller}:{gain_set}"

    @property
    def reference_rac(self) -> str:
        """The label of the RAC run each POFC run is paired with (the first RAC gain
        set's), or "" without RAC."""
        labels = [label for label, ctl, _ in self.runs if ctl == "rac"]
        return labels[0] if labels else ""

    @property
    def recorded(self) -> list[str]:
        """The names of a sample's values (one column of :func:`design` each, recorded
        as ``p.NAME``): the distributions (the design's dimensions), then the ties."""
        return [d.name for d in self.distributions] + [t.name for t in self.ties] + list(self.identified_names)

    @property
    def runs(self) -> list[tuple[str, str, str]]:
        """``(label, controller, gain set)`` of each run of a sample, in order."""
        out = []
        if "pofc" in self.controllers:
            for name, _ in self.gain_sets:
                out.append(("pofc" if len(self.gain_sets) == 1 else f"pofc:{name}", "pofc", name))
        if "rac" in self.controllers:
            sets = self.rac_sets
            for name, _ in sets:
                out.append(("rac" if len(sets) == 1 else f"rac:{name}", "rac", "" if len(sets) == 1 else name))
        return out

    @property
    def nominal(self) -> dict[str, float]:
        """Each design dimension's nominal value, by name: what the controllers assume,
        the nominal robot's (a wheel's distance: its contact point's on the nominal
        robot); for a parameter the robot does not have (the scenario's unmodeled
        effects, the payload, the initial posture, a sensing option), its base value.
        The sensitivity analysis ranks each parameter's distance from it."""
        robot = plant_start_values(self.robot)
        out = {}
        for d in self.distributions:
            wheel = wheel_of_distance(d.name)
            if wheel is not None:
                out[d.name] = math.hypot(robot[f"wheel{wheel}_x"], robot[f"wheel{wheel}_y"])
            else:
                out[d.name] = float(robot.get(d.name, d.base))
        return out

    @property
    def windows(self) -> list[tuple[str, float, float]]:
        return self.scenario.all_windows()

    def index_columns(self) -> list[str]:
        """``INDEX@WINDOW`` on the true pose, then (with sensing) ``INDEX_meas@WINDOW``
        on the measured pose."""
        return index_columns(self.windows, self.scenario.sensing.enabled)

    def resolved(self) -> dict[str, Any]:
        """Everything that shapes the results, as plain data (the digest's input)."""
        sc = self.scenario
        return {
            "samples": self.samples, "seed": self.seed, "sampler": self.sampler, "payload": self.payload,
            "controllers": list(self.controllers), "rac_velocity": self.rac_velocity,
            "scenario": {"duration": sc.duration, "reference": dataclasses.asdict(sc.reference),
                         **({"sensing": sc.sensing.as_dict()} if sc.sensing.enabled else {}),
                         "windows": [list(w) for w in self.windows],
                         "plant": sc.plant_parameters(self.payload)},
            "robot": self.robot.as_dict(), "controller": self.controller.as_dict(),
            "gain_sets": [[n, c.as_dict()] for n, c in self.gain_sets], "plant_base": self.plant_base,
            **({"rac_gain_sets": [[n, c.as_dict()] for n, c in self.rac_gain_sets]} if self.rac_gain_sets else {}),
            "distributions": [_json_bounds(dataclasses.asdict(d)) for d in self.distributions],
            **({"ties": [dataclasses.asdict(t) for t in self.ties]} if self.ties else {}),
            **({"identified": self.identified.as_dict()} if self.identified is not None else {}),
            "accuracy": dataclasses.asdict(self.accuracy),
            "generator": __version__, "scipy": _scipy_version(),
        }


def _json_bounds(d: dict[str, Any]) -> dict[str, Any]:
    """A distribution's fields as JSON: an unbounded side (``low = -inf`` or ``high =
    inf``, a normal or log-normal not truncated there) as the string "-inf" or "inf"."""
    return {k: (("inf" if v > 0 else "-inf") if isinstance(v, float) and math.isinf(v) else v) for k, v in d.items()}


def index_columns(windows: Sequence[tuple[str, float, float]], sensed: bool) -> list[str]:
    """The result columns of the indices: ``INDEX@WINDOW`` on the true pose and, for a
    run with sensing (``sensed``), ``INDEX_meas@WINDOW`` on the measured pose."""
    cols = [f"{i}@{w}" for w, _, _ in windows for i in INDICES]
    return cols + ([f"{i}_meas@{w}" for w, _, _ in windows for i in INDICES] if sensed else [])


def _scipy_version() -> str:
    import scipy

    return scipy.__version__


def _relative(base: Path, value: Any, key: str, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(key, value, "a file name (relative to the study file)", where)
    p = Path(value)
    return p if p.is_absolute() else base / p


def _finite(table: Mapping[str, Any], key: str, where: str, prefix: str, *, minimum: float = -math.inf,
            strict: bool = False) -> float:
    return number(table, key, where, minimum=minimum, strict=strict, prefix=prefix, maximum=1e12)


def _distribution(name: str, table: Any, base: float, rng: "ParameterRange", where: str, key: str = "",
                  origin: str = "the plant FMU's range") -> Distribution:
    """``table``'s distribution of ``name`` (base value ``base``, kept within ``rng``,
    which is ``origin``); errors name ``parameters.KEY.*`` (``key``: ``name``)."""
    key = key or name
    prefix = f"parameters.{key}."
    if not isinstance(table, dict):
        raise ConfigError(f"parameters.{key}", table, "a table with distribution = \"uniform\", \"normal\" or "
                          "\"lognormal\" and its arguments", where)
    kind = table.get("distribution", "<missing>")
    if kind not in DISTRIBUTIONS:
        raise ConfigError(prefix + "distribution", kind, " or ".join(f'"{k}"' for k in DISTRIBUTIONS), where)
    args = DISTRIBUTIONS[kind]
    known = {"distribution", "relative", *args} | ({"low", "high"} if kind != "uniform" else set())
    refuse_unknown(table, known, where, prefix)
    relative = table.get("relative", False)
    if not isinstance(relative, bool):
        raise ConfigError(prefix + "relative", relative, "true (a factor on the base value) or false", where)
    if kind == "uniform":
        a = _finite(table, "low", where, prefix)
        b = _finite(table, "high", where, prefix)
        if not b > a:
            raise ConfigError(prefix + "high", b, f"a number > low = {a:g}", where)
        low, high = a, b
    else:
        a = _finite(table, args[0], where, prefix, minimum=0.0 if kind == "lognormal" else -math.inf,
                    strict=kind == "lognormal")
        b = _finite(table, args[1], where, prefix, minimum=0.0, strict=True)
        low = _finite(table, "low", where, prefix) if "low" in table else -math.inf
        high = _finite(table, "high", where, prefix) if "high" in table else math.inf
        if not high > low:
            raise ConfigError(prefix + "high", high, f"a number > low = {low:g}", where)
        centre = a
        if not low <= centre <= high:
            raise ConfigError(prefix + args[0], a, f"a value within [low, high] = [{low:g}, {high:g}]", where)
    if relative and base == 0.0:
        raise ConfigError(prefix + "relative", True, f"false: {name}'s base value is 0, so a factor on it "
                          "leaves it 0", where)
    dist = Distribution(name, kind, a, b, low, high, relative, base)
    lo, hi = dist.support()
    why = f"a bound that keeps {name} {rng.text()} ({origin}" + \
        ("; the drawn number is a factor on {base:g})".format(base=base) if relative else ")")
    if not rng.holds(lo):
        raise ConfigError(prefix + "low", table.get("low", "<missing>"), why, where)
    if not rng.holds(hi):
        raise ConfigError(prefix + "high", table.get("high", "<missing>"), why, where)
    return dist


#: The shipped study files (``omr-codegen study NAME`` runs one by name).
_STUDIES = Path(__file__).parents[1] / "data" / "studies"


def shipped_studies() -> list[str]:
    """The names of the study files that ship with omr_codegen."""
    return sorted(p.stem for p in _STUDIES.glob("*.toml"))


def load_study(path: str | Path) -> StudySpec:
    """Load and validate a study file (a path, or a name with a separator or ending in
    ``.toml``) or a shipped study by its bare name (:func:`shipped_studies`; the
    rule is :func:`omr_codegen.scenarios.names_a_file`); raises :class:`ConfigError`
    naming the key.

    File names inside it (``scenario`` when not a shipped name, ``robot``,
    ``controller_config``, ``mismatch.robot``) are relative to the study file.
    """
    from omr_codegen.cosim import CONTROLLERS, VELOCITY_SOURCES, sample_count

    if names_a_file(path):
        p = Path(path)
    elif str(path) in shipped_studies():  # a bare name is the shipped study's, whatever is in the directory
        p = _STUDIES / f"{path}.toml"
    else:  # "" too: Path("") is ".", which the user did not write
        raise ConfigError("study", str(path), file_or_name("study", shipped_studies(), str(path)))
    table, text, where = read_toml(p, "", "study")
    base = p.parent
    refuse_unknown(table, _TOP, where)
    samples = table.get("samples", "<missing>")
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_STUDY_SAMPLES:
        raise ConfigError("samples", samples, f"an integer from 1 to {MAX_STUDY_SAMPLES:,}", where)
    seed = table.get("seed", "<missing>")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ConfigError("seed", seed, "an integer from 0 to 2^63 - 1", where)
    sampler = table.get("sampler", "sobol")
    if sampler not in SAMPLERS:
        raise ConfigError("sampler", sampler, " or ".join(f'"{s}"' for s in SAMPLERS), where)
    payload = table.get("payload", True)
    if not isinstance(payload, bool):
        raise ConfigError("payload", payload, "true or false", where)
    controllers = table.get("controllers", list(CONTROLLERS))
    if (not isinstance(controllers, list) or not controllers or len(set(controllers)) != len(controllers)
            or any(c not in CONTROLLERS for c in controllers)):
        raise ConfigError("controllers", controllers, f"a list of distinct controllers from {list(CONTROLLERS)}",
                          where)
    rac_velocity = table.get("rac_velocity", "exact")
    if rac_velocity not in VELOCITY_SOURCES:
        raise ConfigError("rac_velocity", rac_velocity, " or ".join(f'"{v}"' for v in VELOCITY_SOURCES), where)

    def sub(name: str, loader: Callable[[Any], Any], default: Any) -> Any:
        if name not in table:
            return loader(default)
        path = _relative(base, table[name], name, where)  # the study file's own error: not a file's
        return _named(name, lambda: loader(path), where, table[name])

    scen = table.get("scenario", "<missing>")
    if not isinstance(scen, str) or not scen or not (names_a_file(scen) or scen in SHIPPED):
        raise ConfigError("scenario", scen, file_or_name("scenario", SHIPPED, scen if isinstance(scen, str) else ""),
                          where)
    scenario_file = _relative(base, scen, "scenario", where) if names_a_file(scen) else scen
    scenario = _named("scenario", lambda: load_scenario(scenario_file), where, scen)
    if "sensing" in table:  # the study's own [sensing] replaces the scenario's
        from omr_codegen.sensing import load_sensing

        scenario = dataclasses.replace(scenario, sensing=load_sensing(table["sensing"], where))
    robot = sub("robot", load_robot, None)
    given = sub("controller_config", load_controller, None) if "controller_config" in table else None
    controller, controller_source = _study_controller(robot, given)
    sample_count(scenario.duration, controller.T_s, "scenario")
    _named("scenario", lambda: check_sampling(scenario, controller.T_s), where, scen)

    gain_sets = [("base", controller)]
    pofc_tables = _gain_tables(table.get("pofc_gains"), "pofc", "POFC gains", "order, Lambda, K_d, omega_o",
                               {"order", "Lambda", "K_d", "omega_o", "input_gain"}, controller, controllers, where)
    if pofc_tables:
        gain_sets = [(name, _resolved(robot, spec)) for name, spec in pofc_tables]
    rac_gain_sets = _gain_tables(table.get("rac_gains"), "rac", "RAC gains", "K_p, K_d", {"K_p", "K_d"},
                                 controller, controllers, where)

    ranges = plant_parameter_ranges(robot)
    true_robot = robot
    mismatch = table.get("mismatch", {})
    if not isinstance(mismatch, dict):
        raise ConfigError("mismatch", mismatch, "a table (robot = FILE, factors = {NAME = factor})", where)
    refuse_unknown(mismatch, {"robot", "factors"}, where, "mismatch.")
    if "robot" in mismatch:
        true_path = _relative(base, mismatch["robot"], "mismatch.robot", where)
        true_robot = _named("mismatch.robot", lambda: load_robot(true_path), where, mismatch["robot"])
    if true_robot.wheel_count != robot.wheel_count:
        raise ConfigError("mismatch.robot", mismatch.get("robot"), f"a robot of {robot.wheel_count} wheels, as the "
                          "nominal one (the plant has one input per motor)", where)
    plant_base = {**plant_start_values(true_robot), **scenario.plant_parameters(payload)}
    defaults = {n: v.start for n, v in _plant_variables(robot).items()}
    for name in ranges:
        plant_base.setdefault(name, float(defaults[name]))
    factors = mismatch.get("factors", {})
    if not isinstance(factors, dict):
        raise ConfigError("mismatch.factors", factors, "a table NAME = factor", where)
    for name in factors:
        if name not in ranges:
            raise ConfigError(f"mismatch.factors.{name}", factors[name], "a parameter of the plant FMU "
                              f"({', '.join(ranges)})", where)
        f = _finite(factors, name, where, "mismatch.factors.", minimum=0.0, strict=True)
        value = plant_base[name] * f
        if not ranges[name].holds(value):
            raise ConfigError(f"mismatch.factors.{name}", f, f"a factor that keeps {name} {ranges[name].text()}",
                              where)
        plant_base[name] = value

    identified = _identified(table, base, robot, plant_base, ranges, where)
    if identified is not None:
        plant_base.update(identified.values)

    raw = table.get("parameters", {})
    if not isinstance(raw, dict):
        raise ConfigError("parameters", raw, "tables [parameters.NAME]", where)
    raw = _flatten_sensing(raw, where)
    sensing = scenario.sensing
    for name in raw:
        if name in SAMPLED_KEYS:
            _, section, key = name.split(".")
            if getattr(sensing, section) is None:
                raise ConfigError(f"parameters.{name}", raw[name], f"a sensing option of the scenario's; it has no "
                                  f"[sensing.{section}]", where)
            low, strict, high = SAMPLED_KEYS[name]
            ranges = {**ranges, name: ParameterRange(low, strict, high)}
            plant_base = {**plant_base, name: float(getattr(getattr(sensing, section), key))}
    dists, ties = _sampled(raw, ranges, plant_base, robot.wheel_count, where)
    for name in (identified.names if identified is not None else ()):
        if name in raw:
            raise ConfigError(f"parameters.{name}", raw[name], f"no table for {name}: [uncertainty] identified draws "
                              "it, jointly with the other estimated parameters, from the identified covariance", where)

    accuracy = _accuracy(table.get("accuracy"), scenario, where)
    return StudySpec(where=where, text=text, file_sha256=hashlib.sha256(text.encode()).hexdigest(),
                     samples=samples, seed=seed, sampler=sampler, scenario=scenario, payload=payload,
                     controllers=tuple(controllers), rac_velocity=rac_velocity, robot=robot, controller=controller,
                     gain_sets=tuple(gain_sets), plant_base=plant_base, distributions=tuple(dists),
                     accuracy=accuracy, ties=tuple(ties), rac_gain_sets=rac_gain_sets,
                     controller_source=controller_source, identified=identified)


def _identified(table: Mapping[str, Any], base: Path, robot: RobotSpec, plant_base: Mapping[str, float],
                ranges: Mapping[str, "ParameterRange"], where: str) -> Any:
    """The study's ``[uncertainty]`` table: ``identified = FILE`` (relative to the study
    file), the ``identified.json`` that ``omr-codegen identify --out DIR`` wrote. Returns
    its :class:`~omr_codegen.identified.IdentifiedUncertainty`, or None without the
    table. Raises :class:`ConfigError` for a bad table or file, a ``[mismatch]`` beside
    it (the identified robot is the plant's), a robot of another wheel geometry than
    the study's, or an estimate beyond the plant FMU's range."""
    from omr_codegen.identified import load_identified

    raw = table.get("uncertainty")
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ConfigError("uncertainty", raw, 'a table: identified = "DIR/identified.json"', where)
    refuse_unknown(raw, {"identified"}, where, "uncertainty.")
    if "identified" not in raw:
        raise ConfigError("uncertainty.identified", "<missing>", "the identified.json that `omr-codegen identify "
                          "--out DIR` wrote", where)
    if "mismatch" in table:
        raise ConfigError("mismatch", table["mismatch"], "no [mismatch] beside [uncertainty] identified (the "
                          "identified robot is the plant's, its estimates the base values)", where)
    path = _relative(base, raw["identified"], "uncertainty.identified", where)
    found = load_identified(path, "uncertainty.identified", where)
    mine, theirs = plant_start_values(robot), plant_start_values(found.robot)
    geometry = [k for k in mine if k.startswith("wheel")]
    if found.robot.wheel_count != robot.wheel_count or any(
            not math.isclose(mine[k], theirs[k], rel_tol=1e-12, abs_tol=1e-15) for k in geometry):
        raise ConfigError("uncertainty.identified", raw["identified"], f"a robot of the study robot's wheel geometry "
                          f"({robot.wheel_count} wheels as its robot file places them): identify takes the geometry "
                          "as known", where)
    for name, value in found.values.items():
        if not ranges[name].holds(value):
            raise ConfigError("uncertainty.identified", raw["identified"], f"an estimate of {name} "
                              f"{ranges[name].text()} (the plant FMU's range; it is {value:g})", where)
    return found


def _study_controller(robot: RobotSpec, given: ControllerSpec | None) -> tuple[ControllerSpec, str]:
    """The study's controller and where its gains come from: the file's (``given``),
    else the paper's gains for the paper's robot and gains designed for any other
    (:func:`omr_codegen.pipeline.default_controller`), its input gain in numbers."""
    from omr_codegen.spec import is_paper_robot

    if given is not None:
        return _resolved(robot, given), "the controller file"
    if is_paper_robot(robot):
        return load_controller(), "the paper's gains (the built-in controller file, for the paper's robot)"
    from omr_codegen.pipeline import default_controller

    designed = default_controller(robot)
    return _numbers(designed), ("gains designed for the nominal robot (no controller_config; `omr-codegen gains "
                                "--design --robot FILE` prints them)")


def _resolved(robot: RobotSpec, controller: ControllerSpec) -> ControllerSpec:
    """``controller`` with a rule's input gain ("matched", "centred") computed for
    ``robot`` (:func:`omr_codegen.pipeline.default_controller`, which derives the model
    for it) and written as its numbers, so the study's record reads back as a controller
    file."""
    if controller.resolved:
        return controller
    from omr_codegen.pipeline import default_controller

    return _numbers(default_controller(robot, controller))


def _numbers(controller: ControllerSpec) -> ControllerSpec:
    """A resolved ``controller`` with its input gain as the numbers it resolved to."""
    if controller.pofc.input_gain == "paper" or isinstance(controller.pofc.input_gain, tuple):
        return controller
    return controller.with_pofc(input_gain=controller.pofc.b_hat)


def _gain_tables(raw: Any, section: str, gains: str, listed: str, keys: set[str], controller: ControllerSpec,
                 controllers: Sequence[str], where: str) -> tuple[tuple[str, ControllerSpec], ...]:
    """The ``[pofc_gains.NAME]`` or ``[rac_gains.NAME]`` tables (``section`` "pofc" or
    "rac"; ``raw`` the file's value, None without one) as ``(name, controller)`` pairs:
    ``controller`` with the table's ``keys`` replacing its ``[section]`` values (an empty
    table keeps them; ``gains`` and ``listed`` name them in the error lines); () without any."""
    if raw is None:
        return ()
    if section not in controllers:
        raise ConfigError(f"{section}_gains", raw, f'no [{section}_gains] table when controllers has no "{section}" '
                          f"(it is {list(controllers)}: the tables would be ignored)", where)
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"{section}_gains", raw, f"tables [{section}_gains.NAME] of {gains} to replace",
                          where)
    sets = []
    for name, changes in raw.items():
        key = f"{section}_gains.{name}"
        if not _NAME.fullmatch(name):
            raise ConfigError(key, changes, "a gain-set name of letters, digits and '_' (at most 32, starting with "
                              "a letter)", where)
        if not isinstance(changes, dict):
            raise ConfigError(key, changes, f"a table of {gains} ({listed})", where)
        refuse_unknown(changes, keys, where, f"{key}.")
        merged = {**controller.as_dict()}
        merged[section] = {**merged[section], **changes}
        try:
            spec = ControllerSpec.from_table(_lists(merged), where)
        except ConfigError as exc:
            raise ConfigError(f"{key}.{exc.field.removeprefix(section + '.')}", exc.value, exc.expected,
                              where) from None
        sets.append((name, spec))
    return tuple(sets)


def _sampled(raw: Mapping[str, Any], ranges: Mapping[str, ParameterRange], plant_base: Mapping[str, float],
             wheels: int, where: str) -> tuple[list[Distribution], list[Tie]]:
    """The distributions (in the file's order) and the ties of the ``[parameters.*]``
    tables ``raw`` (sensing keys flattened), for a plant of ``wheels`` wheels whose
    parameters' ranges and base values are ``ranges`` and ``plant_base``.

    Besides the plant's parameters, each wheel's ``wheel<i>_distance`` (m, > 0 and at
    most the ``WHEEL_RANGE`` a robot file accepts for a wheel's coordinates; base: the
    true robot's distance) may be drawn, never beside the same wheel's
    ``wheel<i>_x`` or ``wheel<i>_y``. A table ``same_as = "NAME"`` ties its parameter to
    NAME, which must be drawn from a distribution of its own (ties do not chain)."""
    entries = _every_wheel(raw, wheels, where)
    ranges, bases = dict(ranges), dict(plant_base)
    for i in range(1, wheels + 1):
        ranges[f"wheel{i}_distance"] = ParameterRange(0.0, True, WHEEL_RANGE)
        bases[f"wheel{i}_distance"] = math.hypot(plant_base[f"wheel{i}_x"], plant_base[f"wheel{i}_y"])
    dists: list[Distribution] = []
    tied: dict[str, Any] = {}
    for name, (key, table) in entries.items():
        wheel = wheel_of_distance(name)
        if name not in ranges:
            if wheel is not None:
                raise ConfigError(f"parameters.{key}", table, f"a wheel of the robot, which has {wheels} "
                                  f"(wheel1_distance .. wheel{wheels}_distance)", where)
            raise ConfigError(f"parameters.{key}", table, "a parameter of the plant FMU, a sensing option or a "
                              f"wheel's distance ({', '.join(ranges)})", where)
        if wheel is not None and bases[name] == 0.0:
            raise ConfigError(f"parameters.{key}", table, f"a wheel off the robot's centre: wheel {wheel}'s contact "
                              "point is at the centre, so no ray says where another distance puts it", where)
        if isinstance(table, dict) and "same_as" in table:
            tied[name] = table
            continue
        origin = ("a distance from the robot's centre" if wheel is not None else
                  "the sensing option's range" if name in SAMPLED_KEYS else "the plant FMU's range")
        dists.append(_distribution(name, table, bases[name], ranges[name], where, key, origin))
    names = [d.name for d in dists] + list(tied)
    for name in names:
        wheel = wheel_of_distance(name)
        both = [f"wheel{wheel}_{c}" for c in "xy" if f"wheel{wheel}_{c}" in names] if wheel is not None else []
        if both:
            key, table = entries[name]
            raise ConfigError(f"parameters.{key}", table, f"no [parameters.{both[0]}] beside it: {name} sets "
                              f"wheel{wheel}_x and wheel{wheel}_y together, along the ray from the centre", where)
    drawn = {d.name: d for d in dists}
    ties = []
    for name, table in tied.items():
        prefix = f"parameters.{name}."
        target = table["same_as"]
        extra = next((k for k in table if k != "same_as"), None)
        if extra is not None:
            raise ConfigError(prefix + extra, table[extra], f"nothing beside same_as: {name} takes the draw of "
                              f"{target!r} and has no distribution of its own", where)
        if isinstance(target, str) and target in tied:
            raise ConfigError(prefix + "same_as", target, f"a parameter drawn from a distribution of its own; {target} "
                              f"is itself tied (same_as = {tied[target]['same_as']!r}), and ties do not chain", where)
        if not isinstance(target, str) or target not in drawn:
            raise ConfigError(prefix + "same_as", target, "a parameter this file draws from a distribution ("
                              f"{', '.join(drawn) or 'none'})", where)
        tie = Tie(name, target, bases[name])
        follower = tie.follow(drawn[target])
        lo, hi = follower.support()
        if (follower.relative and tie.base == 0.0) or not (ranges[name].holds(lo) and ranges[name].holds(hi)):
            raise ConfigError(prefix + "same_as", target, f"a parameter whose draw keeps {name} {ranges[name].text()}: "
                              f"{tie.describe(drawn[target])} spans [{lo:g}, {hi:g}]", where)
        ties.append(tie)
    return dists, ties


def _every_wheel(raw: Mapping[str, Any], wheels: int, where: str) -> dict[str, tuple[str, Any]]:
    """Each ``[parameters.*]`` table by the parameter it draws, with its key:
    ``[parameters.wheel_distance]`` stands for ``wheel1_distance .. wheelN_distance``,
    each its own independent draw (its own design dimension) of that distribution."""
    if EVERY_WHEEL_DISTANCE not in raw:
        return {k: (k, v) for k, v in raw.items()}
    table = raw[EVERY_WHEEL_DISTANCE]
    if isinstance(table, dict) and "same_as" in table:
        raise ConfigError(f"parameters.{EVERY_WHEEL_DISTANCE}.same_as", table["same_as"], "a distribution: "
                          f"{EVERY_WHEEL_DISTANCE} gives every wheel its own draw (tie one wheel with "
                          "[parameters.wheel<i>_distance] same_as)", where)
    out: dict[str, tuple[str, Any]] = {}
    for key, value in raw.items():
        if wheel_of_distance(key) is not None:
            raise ConfigError(f"parameters.{key}", value, f"no such table beside [parameters.{EVERY_WHEEL_DISTANCE}], "
                              "which draws every wheel's distance", where)
        if key == EVERY_WHEEL_DISTANCE:
            out.update({f"wheel{i}_distance": (key, value) for i in range(1, wheels + 1)})
        else:
            out[key] = (key, value)
    return out


def _flatten_sensing(raw: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``[parameters.sensing.encoders.noise]`` (nested tables) as the key
    ``sensing.encoders.noise``; every other entry unchanged."""
    out = {k: v for k, v in raw.items() if k != "sensing"}
    if "sensing" in raw:
        nested = raw["sensing"]
        known = sorted(SAMPLED_KEYS)
        if not isinstance(nested, dict):
            raise ConfigError("parameters.sensing", nested, f"tables [parameters.KEY] for KEY in {', '.join(known)}",
                              where)
        sections = sorted({k.split(".")[1] for k in SAMPLED_KEYS})
        for section, keys in nested.items():
            if section == "seed":
                raise ConfigError("parameters.sensing.seed", keys, f"one of {', '.join(known)}: sensing.seed cannot "
                                  "be drawn (it seeds the noise, and every sample already has a noise stream of "
                                  "its own, from the seed and the sample's number)", where)
            if section in sections and isinstance(keys, dict) and {"distribution", "same_as"} & keys.keys():
                raise ConfigError(f"parameters.sensing.{section}", keys, f"one of {', '.join(known)}: sensing."
                                  f"{section} is a section of options, each drawn from a table of its own such as "
                                  f"[parameters.{next(k for k in known if k.split('.')[1] == section)}]", where)
            if not isinstance(keys, dict):
                raise ConfigError(f"parameters.sensing.{section}", keys, f"one of {', '.join(known)}", where)
            for key, spec_table in keys.items():
                name = f"sensing.{section}.{key}"
                if name not in SAMPLED_KEYS:
                    raise ConfigError(f"parameters.{name}", spec_table, f"one of {', '.join(known)}", where)
                out[name] = spec_table
    return out


def _plant_variables(robot: RobotSpec) -> dict[str, Any]:
    from omr_codegen.fmu import plant_spec

    return {v.name: v for v in plant_spec(robot).variables if v.causality == "parameter"}


def _lists(d: Mapping[str, Any]) -> dict[str, Any]:
    """A spec's ``as_dict`` with tuples as lists (the TOML loader's types)."""
    return {k: _lists(v) if isinstance(v, dict) else list(v) if isinstance(v, tuple) else v for k, v in d.items()}


class _FileError(ConfigError):
    """A problem in a file the study file names: one line naming the study file's key
    and the value it gave, then the file's own error line."""

    def __init__(self, key: str, value: Any, inner: ConfigError, where: str):
        self.inner = inner
        super().__init__(key, value, inner.expected, where)

    def line(self) -> str:
        if self.inner.field.startswith("--"):  # the file itself (missing, unreadable): say it once
            return f"{self.where}: {self.field} = {self.value!r}: expected {self.inner.expected}"
        return f"{self.where}: {self.field} = {self.value!r}: {self.inner.line()}"


def _named(key: str, load: Callable[[], Any], where: str, value: Any = None) -> Any:
    """Run ``load``; a :class:`ConfigError` from the file it reads is re-raised as one
    line that names the study file's key too."""
    try:
        return load()
    except _FileError:
        raise
    except ConfigError as exc:
        raise _FileError(key, value if value is not None else exc.value, exc, where) from None


def _accuracy(raw: Any, scenario: Scenario, where: str) -> Accuracy:
    windows = [w for w, _, _ in scenario.all_windows()]
    if raw is None:
        return Accuracy("MAE_xy", windows[-1], 0.01)
    if not isinstance(raw, dict):
        raise ConfigError("accuracy", raw, '{index = "MAE_xy", window = "steady", below = 0.01}', where)
    refuse_unknown(raw, {"index", "window", "below"}, where, "accuracy.")
    index = raw.get("index", "MAE_xy")
    if index not in INDICES:
        raise ConfigError("accuracy.index", index, " or ".join(INDICES), where)
    window = raw.get("window", windows[-1])
    if window not in windows:
        raise ConfigError("accuracy.window", window, f"one of the scenario's windows ({', '.join(windows)})", where)
    below = _finite(raw, "below", where, "accuracy.", minimum=0.0, strict=True)
    return Accuracy(index, window, below)

