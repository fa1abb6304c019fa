"""Robustness studies: many closed-loop co-simulations over uncertain robots, on Dask.

A study file (TOML) names the scenario, the controllers (and optionally several POFC
gain sets), the nominal robot the controllers are built from, the plant's true robot
(a second robot file and per-parameter factors: the model mismatch), distributions
over any parameter of the plant FMU, the number of samples, the sampler and its seed.
Besides the plant's own parameters, ``[parameters.wheel<i>_distance]`` draws wheel i's
contact-point distance from the centre (m), which moves ``wheel<i>_x`` and
``wheel<i>_y`` together along the ray through the true robot's contact point (its polar
angle kept); ``[parameters.wheel_distance]`` gives every wheel its own independent
draw of one distribution. ``[parameters.NAME] same_as = "OTHER"`` ties NAME to
OTHER's draw (the same drawn number: with ``relative = true`` on OTHER, the same factor
on NAME's own base value, else the same value); a tie is recorded with the sample but
is not a design dimension (nor a parameter of the sensitivity analysis).
:func:`load_study` validates it (one :class:`ConfigError` naming the key);
:func:`design` draws the samples (``scipy.stats.qmc``, Sobol or Latin hypercube,
reproducible from the seed); :func:`run_study` builds each FMU once (cached by its
build digest), runs every sample through the FMUs on a Dask cluster (or in this
process), streams the results to Parquet as samples finish, and publishes the
consolidated results, the figures and the summary (:mod:`omr_codegen.study_analysis`).

Nothing is recompiled per sample: the robot's physical parameters, the unmodeled
effects and the payload are run-time parameters of the plant FMU. The controllers
are built from the nominal robot only (POFC uses only its wheel geometry).

Execution. The samples go to Dask in chunks (:func:`chunks`: about eight a thread, at
most :data:`MAX_CHUNK` samples each), one task per chunk; a task runs its samples in
turn, and each sample's controllers in turn. Workers keep one instance of each FMU per
thread (the FMU bytes are a task result every worker fetches once; instances are never
pickled) and reset it (``fmi2Reset``) between runs. A sample's results depend only on
the sample, never on the worker, its chunk, the number of workers or the order: they
are identical in-process (no Dask: one sample after another), on a ``LocalCluster``
and on any scheduler. A killed worker's chunks are rerun by Dask.

Output, and how it coexists with the manifest. The output directory is shared by the
rules of :mod:`omr_codegen.fsutil`. Finished samples are streamed as Parquet part
files ``parts/<digest16>-<seq>.parquet``; each part is one :func:`publish` of its own
(temporary sibling, claim in the manifest, rename), so every part on disk is complete
and owned by the ``study`` verb; the set of parts is the one output that is partial
by design. ``parts/`` is locked for the whole run (a second run into the same
directory refuses). At the end, ``results.parquet`` (every row, sorted by sample and
run), ``summary.md``, ``summary.json``, the figures and a copy of the study file are
published together with the parts (stage ``study``, pruning what an earlier study
there wrote). ``--resume`` reads the parts of this very study (its digest: the
resolved study, the referenced files' contents and the FMUs' build digests) and runs
only the samples missing; a part of another study there is refused unless ``--force``,
and a part of this study that is not the tool's intact output (damaged, edited, not in
the manifest) is refused unless ``--resume --force``, which deletes it (under the lock)
and reruns its samples.
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import hashlib
import json
import math
import os
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np

from omr_codegen import __version__
from omr_codegen.errors import ConfigError, FmuError
from omr_codegen.fmu.spec import is_motor
from omr_codegen.lower import plant_start_values
from omr_codegen.scenarios import Reference, Scenario, check_sampling, load_scenario
from omr_codegen.sensing import PERFECT, SAMPLED_KEYS, Sensing, is_integer_key
from omr_codegen.spec import ControllerSpec, RobotSpec, load_controller, load_robot, number, read_toml, \
    refuse_unknown, WHEEL_RANGE

__all__ = ["Distribution", "Tie", "StudySpec", "load_study", "design", "plant_parameter_ranges", "run_study",
           "StudyResult", "RESULT_KEYS", "DEFAULT_STUDY_DIR"]

#: Where `omr-codegen study` writes by default.
DEFAULT_STUDY_DIR = Path("study")

#: Most samples a study may have (the design is held in memory: 8 bytes per value).
MAX_STUDY_SAMPLES = 1_000_000

SAMPLERS = ("sobol", "lhs")
DISTRIBUTIONS = {"uniform": ("low", "high"), "normal": ("mean", "std"), "lognormal": ("median", "sigma")}
INDICES = ("IAE_xy", "IAE_theta", "MAE_xy", "MAE_theta")

#: The columns every result row has besides the sampled values (``p.NAME``) and the
#: indices (``INDEX@WINDOW``).
RESULT_KEYS = ("sample", "run", "controller", "gain_set", "status", "message", "saturation")

_TOP = {"samples", "seed", "sampler", "scenario", "payload", "controllers", "robot", "controller_config",
        "rac_velocity", "accuracy", "mismatch", "pofc_gains", "parameters", "sensing"}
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
    """A validated study file (see the module docstring and ``studies/*.toml``)."""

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

    @property
    def recorded(self) -> list[str]:
        """The names of a sample's values (one column of :func:`design` each, recorded
        as ``p.NAME``): the distributions (the design's dimensions), then the ties."""
        return [d.name for d in self.distributions] + [t.name for t in self.ties]

    @property
    def runs(self) -> list[tuple[str, str, str]]:
        """``(label, controller, gain set)`` of each run of a sample, in order."""
        out = []
        if "pofc" in self.controllers:
            for name, _ in self.gain_sets:
                out.append(("pofc" if len(self.gain_sets) == 1 else f"pofc:{name}", "pofc", name))
        if "rac" in self.controllers:
            out.append(("rac", "rac", ""))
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
            "distributions": [_json_bounds(dataclasses.asdict(d)) for d in self.distributions],
            **({"ties": [dataclasses.asdict(t) for t in self.ties]} if self.ties else {}),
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
_STUDIES = Path(__file__).parent / "studies"


def shipped_studies() -> list[str]:
    """The names of the study files that ship with omr_codegen."""
    return sorted(p.stem for p in _STUDIES.glob("*.toml"))


def load_study(path: str | Path) -> StudySpec:
    """Load and validate a study file (or a shipped one by name, see
    :func:`shipped_studies`); raises :class:`ConfigError` naming the key.

    File names inside it (``scenario`` when not a shipped name, ``robot``,
    ``controller_config``, ``mismatch.robot``) are relative to the study file.
    """
    from omr_codegen.cosim import CONTROLLERS, VELOCITY_SOURCES, sample_count

    if str(path) == "":  # Path("") is ".", which the user did not write
        raise ConfigError("study", "", f"a study file (TOML) or a shipped study's name "
                          f"({', '.join(shipped_studies())})")
    p = Path(path)
    if str(path) in shipped_studies() and not p.exists():
        p = _STUDIES / f"{path}.toml"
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
    if not isinstance(scen, str) or not scen:
        raise ConfigError("scenario", scen, "a shipped scenario (circle, lemniscate) or a TOML file", where)
    from omr_codegen.scenarios import SHIPPED

    scenario_file = scen if scen in SHIPPED else _relative(base, scen, "scenario", where)
    scenario = _named("scenario", lambda: load_scenario(scenario_file), where, scen)
    if "sensing" in table:  # the study's own [sensing] replaces the scenario's
        from omr_codegen.sensing import load_sensing

        scenario = dataclasses.replace(scenario, sensing=load_sensing(table["sensing"], where))
    robot = sub("robot", load_robot, None)
    controller = sub("controller_config", load_controller, None)
    sample_count(scenario.duration, controller.T_s, "scenario")
    _named("scenario", lambda: check_sampling(scenario, controller.T_s), where, scen)

    gain_sets = [("base", controller)]
    raw_gains = table.get("pofc_gains")
    if raw_gains is not None:
        if "pofc" not in controllers:
            raise ConfigError("pofc_gains", raw_gains, f'no [pofc_gains] table when controllers has no "pofc" (it is '
                              f"{controllers}: the tables would be ignored)", where)
        if not isinstance(raw_gains, dict) or not raw_gains:
            raise ConfigError("pofc_gains", raw_gains, "tables [pofc_gains.NAME] of POFC gains to replace", where)
        gain_sets = []
        for name, changes in raw_gains.items():
            if not _NAME.fullmatch(name):
                raise ConfigError(f"pofc_gains.{name}", changes, "a gain-set name of letters, digits and '_' "
                                  "(at most 32, starting with a letter)", where)
            if not isinstance(changes, dict):
                raise ConfigError(f"pofc_gains.{name}", changes, "a table of POFC gains (order, Lambda, K_d, "
                                  "omega_o)", where)
            refuse_unknown(changes, {"order", "Lambda", "K_d", "omega_o"}, where, f"pofc_gains.{name}.")
            merged = {**controller.as_dict()}
            merged["pofc"] = {**merged["pofc"], **changes}
            try:
                spec = ControllerSpec.from_table(_lists(merged), where)
            except ConfigError as exc:
                raise ConfigError(f"pofc_gains.{name}.{exc.field.removeprefix('pofc.')}", exc.value, exc.expected,
                                  where) from None
            gain_sets.append((name, spec))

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

    accuracy = _accuracy(table.get("accuracy"), scenario, where)
    return StudySpec(where=where, text=text, file_sha256=hashlib.sha256(text.encode()).hexdigest(),
                     samples=samples, seed=seed, sampler=sampler, scenario=scenario, payload=payload,
                     controllers=tuple(controllers), rac_velocity=rac_velocity, robot=robot, controller=controller,
                     gain_sets=tuple(gain_sets), plant_base=plant_base, distributions=tuple(dists),
                     accuracy=accuracy, ties=tuple(ties))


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


# --------------------------------------------------------------------------- #
# Sampling
# --------------------------------------------------------------------------- #


def unit_design(dimensions: int, samples: int, sampler: str, seed: int) -> np.ndarray:
    """``samples`` points in the unit cube ``[0, 1)^dimensions``: scrambled Sobol
    (its first ``samples`` points; balanced at powers of 2) or a Latin hypercube,
    reproducible from ``seed``."""
    from scipy.stats import qmc

    if dimensions == 0:
        return np.zeros((samples, 0))
    if sampler == "sobol":
        engine = qmc.Sobol(dimensions, scramble=True, rng=np.random.default_rng(seed))
        with warnings.catch_warnings():  # "balance properties ... require n = 2^m": said in the docs
            warnings.simplefilter("ignore", UserWarning)
            return engine.random(samples)
    return qmc.LatinHypercube(dimensions, rng=np.random.default_rng(seed)).random(samples)


def design(spec: StudySpec) -> np.ndarray:
    """The study's samples: one row per sample, one column per name of
    ``spec.recorded``, in the parameters' own units. The distributions are the design's
    dimensions (in the order of the file); a tie's column is its target's draw, at the
    same unit-cube coordinates."""
    u = unit_design(len(spec.distributions), spec.samples, spec.sampler, spec.seed)
    column = {d.name: j for j, d in enumerate(spec.distributions)}
    values = [d.values(u[:, j]) for j, d in enumerate(spec.distributions)]
    values += [t.follow(spec.distributions[column[t.target]]).values(u[:, column[t.target]]) for t in spec.ties]
    # a whole-number sensing option is recorded as the integer the run uses
    values = [np.rint(v) if is_integer_key(name) else v for name, v in zip(spec.recorded, values)]
    return np.column_stack(values) if values else u


def sample_parameters(spec: StudySpec, values: np.ndarray) -> dict[str, float]:
    """The plant FMU's parameters (and the ``sensing.*`` values) for one row of
    :func:`design`: a ``wheel<i>_distance`` sets ``wheel<i>_x`` and ``wheel<i>_y``
    (:func:`contact_point`)."""
    params = dict(spec.plant_base)
    for name, v in zip(spec.recorded, values):
        wheel = wheel_of_distance(name)
        if wheel is None:
            params[name] = float(v)
        else:
            params[f"wheel{wheel}_x"], params[f"wheel{wheel}_y"] = contact_point(spec.plant_base, wheel, float(v))
    return params


# --------------------------------------------------------------------------- #
# One sample, on a worker
# --------------------------------------------------------------------------- #


@dataclass(frozen=True)
class Job:
    """What every task of a study shares: small and picklable (FMUs travel as bytes,
    by their SHA-256, in ``blobs``)."""

    reference: Reference
    duration: float
    windows: tuple[tuple[str, float, float], ...]
    u_max: float
    rac_velocity: str
    plant: str
    runs: tuple[tuple[str, str, str, str], ...]  # (label, controller, gain set, FMU sha256)
    sensing: Sensing = PERFECT  # the scenario's; a sample's sensing.* values go into it


#: This process's FMU instances, by (FMU sha256, thread): reused across samples.
_INSTANCES: dict[tuple[str, int], Any] = {}
_FILES: dict[str, Path] = {}
_LOCK = threading.Lock()
_DIR: list[str] = []


def _close_instances() -> None:
    for slave in list(_INSTANCES.values()):
        try:
            slave.close()
        except Exception:  # noqa: BLE001 - at exit, best effort
            pass
    _INSTANCES.clear()
    for d in _DIR:
        shutil.rmtree(d, ignore_errors=True)


atexit.register(_close_instances)


def _instance(sha: str, blobs: Mapping[str, bytes]) -> Any:
    from omr_codegen.native_master import NativeSlave  # the native master: FMPy's bits, faster

    key = (sha, threading.get_ident())
    slave = _INSTANCES.get(key)
    if slave is None:
        with _LOCK:
            if sha not in _FILES:
                data = blobs[sha]
                if hashlib.sha256(data).hexdigest() != sha:
                    raise RuntimeError(f"FMU bytes do not match their digest {sha[:12]}")
                if not _DIR:
                    _DIR.append(tempfile.mkdtemp(prefix="omr-study-fmus-"))
                path = Path(_DIR[0]) / f"{sha}.fmu"
                path.write_bytes(data)
                _FILES[sha] = path
        slave = _INSTANCES[key] = NativeSlave(_FILES[sha])
    return slave


def _drop_instance(sha: str) -> None:
    slave = _INSTANCES.pop((sha, threading.get_ident()), None)
    if slave is not None:
        try:
            slave.close()
        except Exception:  # noqa: BLE001 - an instance in error state
            pass


def run_sample(job: Job, sample: int, params: Mapping[str, float], blobs: Mapping[str, bytes]) -> list[dict]:
    """Co-simulate every run of one sample; returns one row per run (``RESULT_KEYS``
    and the indices, ``INDEX@WINDOW``). An FMU error, a non-finite index or a
    controller saturated throughout the last window is recorded as the row's
    ``status``, never raised."""
    from omr_codegen.cosim import closed_loop
    from omr_codegen.metrics import measured_indices, run_indices

    rows = []
    sensed = job.sensing.enabled
    columns = index_columns(job.windows, sensed)
    sensing = job.sensing.with_values({k: v for k, v in params.items() if k.startswith("sensing.")})
    params = {k: v for k, v in params.items() if not k.startswith("sensing.")}
    for label, controller, gain_set, sha in job.runs:
        row: dict[str, Any] = {"sample": sample, "run": label, "controller": controller, "gain_set": gain_set,
                               "status": "ok", "message": "", "saturation": math.nan}
        try:
            plant, ctrl = _instance(job.plant, blobs), _instance(sha, blobs)
            run = closed_loop(plant, ctrl, controller, job.reference, job.duration, params,
                              rac_velocity=job.rac_velocity, sensing=sensing, sensing_stream=(sample,))
        except FmuError as exc:
            _drop_instance(job.plant)
            _drop_instance(sha)
            row.update(status="fmu_error", message=exc.line())
            row.update({c: math.nan for c in columns})
            rows.append(row)
            continue
        d = run.data
        with np.errstate(invalid="ignore", over="ignore"):
            for ind in run_indices(d, list(job.windows)):
                for i in INDICES:
                    row[f"{i}@{ind.name}"] = float(getattr(ind, i))
            if sensed:
                for ind in measured_indices(d, list(job.windows)):
                    for i in INDICES:
                        row[f"{i}_meas@{ind.name}"] = float(getattr(ind, i))
            motors = [name for name in d.dtype.names if is_motor(name)]
            u = np.abs(np.stack([d[name] for name in motors]))
            saturated = np.max(u, axis=0) >= job.u_max * (1 - 1e-9)
        row["saturation"] = float(np.mean(saturated))
        _, a, b = job.windows[-1]
        last = (d["t"] >= a - 1e-9) & (d["t"] <= b + 1e-9)
        finite = all(math.isfinite(row[f"{i}@{w}"]) for w, _, _ in job.windows for i in INDICES)
        if not finite or not all(np.all(np.isfinite(d[s])) for s in ("x", "y", "theta", *motors)):
            row.update(status="nonfinite", message="a signal or an index is not finite")
        elif np.all(saturated[last]):
            row.update(status="saturated", message=f"|u| at u_max = {job.u_max:g} V throughout "
                       f"{job.windows[-1][0]} ({a:g}-{b:g} s)")
        rows.append(row)
    return rows


def _fmu_blobs(blobs: Mapping[str, bytes]) -> Mapping[str, bytes]:
    """The FMU bytes as a Dask task's result: every worker fetches it once, and Dask can
    recompute it (from the task itself) if the workers holding it die."""
    return blobs


# --------------------------------------------------------------------------- #
# The Parquet store
# --------------------------------------------------------------------------- #

PARTS = "parts"
_PART = re.compile(r"^([0-9a-f]{16})-(\d{6})\.parquet$")


class ResultStore:
    """The parts of one study in ``root/parts/``: each part one complete Parquet file,
    published on its own (claimed in the manifest before its rename)."""

    def __init__(self, root: Path, digest: str, columns: Sequence[str], param_columns: Sequence[str],
                 force: bool):
        self.root, self.digest, self.force = root, digest, force
        self.prefix = digest[:16]
        self.columns = list(columns)
        self.param_columns = list(param_columns)
        self.seq = 0

    def schema(self):
        import pyarrow as pa

        fields = [pa.field("sample", pa.int64())]
        fields += [pa.field(k, pa.string()) for k in ("run", "controller", "gain_set", "status", "message")]
        fields += [pa.field("saturation", pa.float64())]
        fields += [pa.field(c, pa.float64()) for c in self.param_columns + self.columns]
        return pa.schema(fields, metadata={"omr_study_sha256": self.digest, "generator": f"omr-codegen {__version__}"})

    def existing(self) -> tuple[list[Path], list[Path]]:
        """This study's parts, and the parts of other studies, under ``parts/``."""
        d = self.root / PARTS
        mine, others = [], []
        if d.is_dir() and not d.is_symlink():
            for p in sorted(d.iterdir()):
                m = _PART.match(p.name)
                if m:
                    (mine if m.group(1) == self.prefix else others).append(p)
        return mine, others

    def survey(self, paths: Iterable[Path]) -> tuple[dict[Path, Any], list[tuple[Path, str]]]:
        """This study's parts ``paths`` sorted into the intact ones (owned, unedited,
        readable, of this study: their Arrow tables, by path) and the others, each with
        what is wrong with it (damaged, edited, or not written by the ``study`` verb).
        Raises :class:`ConfigError` for a directory that has a part's name."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        from omr_codegen.fsutil import _sha256, owned_files

        owned = owned_files(self.root)
        intact: dict[Path, Any] = {}
        damaged: list[tuple[Path, str]] = []
        for p in paths:
            self.seq = max(self.seq, int(_PART.match(p.name).group(2)) + 1)  # type: ignore[union-attr]
            if p.is_dir() and not p.is_symlink():
                raise ConfigError("--out", str(p), "a part file where a part's name is; it is a directory, which "
                                  "the tool never deletes (move it away)")
            entry = owned.get(f"{PARTS}/{p.name}")
            if p.is_symlink() or not p.is_file():
                damaged.append((p, "is a symbolic link or not a regular file"))
            elif entry is None:
                damaged.append((p, "is not in the manifest (omr-codegen did not write it)"))
            elif entry.stage != "study":
                damaged.append((p, f"was written by `omr-codegen {entry.stage or 'an unknown verb'}`, not study"))
            elif not entry.matches(_sha256(p)):
                damaged.append((p, "was changed since omr-codegen wrote it"))
            else:
                try:
                    table = pq.read_table(p)
                except (OSError, pa.ArrowException):
                    damaged.append((p, "is not a readable Parquet file"))
                    continue
                meta = table.schema.metadata or {}
                if meta.get(b"omr_study_sha256", b"").decode() != self.digest:
                    damaged.append((p, f"is not a part of this study (sha256 {self.digest[:12]})"))
                    continue
                try:
                    intact[p] = table.cast(self.schema())
                except (pa.ArrowException, ValueError, TypeError):
                    damaged.append((p, "does not have this study's columns"))
        return intact, damaged

    def load(self, tables: Mapping[Path, Any]):
        """The rows of the intact parts' ``tables`` (see :meth:`survey`) as one Arrow table."""
        import pyarrow as pa

        if not tables:
            return pa.Table.from_pylist([], schema=self.schema())
        return pa.concat_tables(list(tables.values()))

    def write(self, rows: list[dict]) -> Path:
        """Publish ``rows`` as the next part file; returns its path."""
        import io

        import pyarrow as pa
        import pyarrow.parquet as pq

        from omr_codegen.fsutil import publish

        table = pa.Table.from_pylist(rows, schema=self.schema())
        buf = io.BytesIO()
        pq.write_table(table, buf)
        name = f"{PARTS}/{self.prefix}-{self.seq:06d}.parquet"
        self.seq += 1
        publish({name: buf.getvalue()}, self.root, stage="study", force=self.force, prune=False,
                about={"generator": f"omr-codegen {__version__}", "study_sha256": self.digest, "complete": False})
        return self.root / name


# --------------------------------------------------------------------------- #
# Running a study
# --------------------------------------------------------------------------- #


class Progress:
    """A progress line on ``stream``: samples done, rate and ETA (rewritten in place on a
    terminal, else a line every ``every`` seconds and at the end)."""

    def __init__(self, total: int, done: int, stream: Any = None, every: float = 10.0):
        self.total, self.start_done, self.done = total, done, done
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = self.last = time.monotonic()
        self.every = every
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())

    def line(self) -> str:
        elapsed = time.monotonic() - self.t0
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 and new else 0.0
        left = self.total - self.done
        eta = f"{int(left / rate) // 60}:{int(left / rate) % 60:02d}" if rate > 0 else "?"
        return (f"study: {self.done}/{self.total} samples ({100 * self.done / max(self.total, 1):.0f} %), "
                f"{rate:.1f} samples/s, ETA {eta}")

    def update(self, n: int = 1) -> None:
        self.done += n
        now = time.monotonic()
        if self.tty:
            print(f"\r{self.line()}   ", end="", file=self.stream, flush=True)
        elif now - self.last >= self.every or self.done == self.total:
            print(self.line(), file=self.stream, flush=True)
            self.last = now

    def close(self) -> None:
        if self.tty:
            print(file=self.stream, flush=True)


@dataclass
class StudyResult:
    """What :func:`run_study` did and wrote."""

    root: Path
    digest: str
    files: list[str]
    ran: int
    resumed: int
    wall_time: float
    summary: Any = None


def build_study_fmus(spec: StudySpec, work: Path, allow_uncertified: bool = False) -> tuple[dict[str, Path], dict]:
    """Build the plant, RAC and each POFC gain set's FMU once (a gain set whose build
    digest repeats is built once) in ``work``. Returns ``(FMU path by role, build
    digests by role)``; roles are ``plant``, ``rac`` and ``pofc:NAME``."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.emit import make_stamp, require_certificate
    from omr_codegen.fmu import compile_fmus
    from omr_codegen.lower import lower
    from omr_codegen.model import derive

    model = derive(spec.robot)
    by_digest: dict[str, Path] = {}
    paths: dict[str, Path] = {}
    digests: dict[str, str] = {}
    wanted: list[tuple[str, ControllerSpec, tuple[str, ...]]] = [("base", spec.controller, ("omr_plant", "omr_rac"))]
    if "pofc" in spec.controllers:
        wanted += [(name, c, ("omr_pofc",)) for name, c in spec.gain_sets]
    for name, controller, only in wanted:
        lowered = lower(model, spec.robot, controller)
        cert = certify_pipeline(lowered)
        if not cert.holds:
            require_certificate(cert, allow_uncertified)
        stamp = make_stamp(spec.robot, controller, cert)
        for ident in only:
            role = {"omr_plant": "plant", "omr_rac": "rac"}.get(ident, f"pofc:{name}")
            key = f"{ident}:{stamp.digest}"
            if key not in by_digest:
                built = compile_fmus(lowered, stamp, work / f"{ident}-{stamp.digest[:16]}",
                                     only=(ident,))
                by_digest[key] = built[ident]
            paths[role], digests[role] = by_digest[key], stamp.digest
    return paths, digests


def study_digest(spec: StudySpec, fmu_digests: Mapping[str, str]) -> str:
    """The identity of a study's results: the resolved study and the FMUs' build digests."""
    blob = json.dumps({"study": spec.resolved(), "fmus": dict(sorted(fmu_digests.items()))}, sort_keys=True,
                      allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


def local_cluster(workers: int | None = None):
    """A Dask ``LocalCluster`` of ``workers`` processes (default: one per core), one
    thread each, that hands every submitted chunk of samples out at once, its workers
    deaf to a terminal's Ctrl-C (the study handles it)."""
    import logging

    import dask
    from distributed import LocalCluster

    n = workers or os.cpu_count() or 1
    # A study submits all its chunks at once, each of about the same cost: without
    # queuing, the scheduler hands them all out, so a worker never waits a round trip
    # for its next chunk (with Dask's default, 1.1 tasks a thread, each worker idles
    # for milliseconds between tasks). A scheduler started by hand gets the same
    # with DASK_DISTRIBUTED__SCHEDULER__WORKER_SATURATION=inf (see the README).
    # Nor do the workers profile themselves (Dask samples their threads' stacks every 10
    # ms for its dashboard, which a study does not open: 7 % of a worker's CPU time here).
    with dask.config.set({"distributed.scheduler.worker-saturation": math.inf,
                          "distributed.worker.profile.enabled": False}), _workers_ignore_sigint():
        # silence_logs: the workers' own log lines (a heartbeat that fails while an
        # interrupted study closes its cluster) are not the user's business; what a
        # sample does wrong is in its row, what the study does wrong is the one line
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None,
                            silence_logs=logging.CRITICAL)


@contextlib.contextmanager
def _workers_ignore_sigint():
    """Start worker processes with SIGINT ignored (they inherit it, and Python then
    installs no KeyboardInterrupt handler in them): a Ctrl-C in the terminal reaches
    the whole process group, and only this process should act on it (keeping what
    finished, closing the cluster), not every worker with a traceback of its own."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _client(workers: int | None, scheduler: str | None):
    """A Dask client: on ``scheduler`` (an address), else on a new :func:`local_cluster`."""
    from distributed import Client

    if scheduler is not None:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError, ValueError) as exc:
            raise ConfigError("--scheduler", scheduler, f"the address of a running Dask scheduler ({exc})") from None
    cluster = local_cluster(workers)
    return Client(cluster), cluster


def run_study(spec: StudySpec, out_dir: str | Path = DEFAULT_STUDY_DIR, *, workers: int | None = None,
              scheduler: str | None = None, resume: bool = False, force: bool = False,
              allow_uncertified: bool = False, progress: Any = None, batch: int | None = None,
              flush_seconds: float = 5.0, fmus: tuple[dict[str, Path], dict] | None = None) -> StudyResult:
    """Run ``spec`` and publish its results into ``out_dir``.

    ``workers = 0`` runs in this process (no Dask); otherwise a ``LocalCluster`` of
    ``workers`` processes (default one per core), or the cluster at ``scheduler``.
    ``resume`` keeps the finished samples of this same study and runs the rest;
    without it, finished samples of this study there are refused (so none is run
    twice by mistake); ``resume`` with ``force`` also deletes the parts of this study
    that are not the tool's intact output (damaged, edited, unowned) and reruns their
    samples. ``batch`` samples (default: about 1 % of the study, at least 8)
    or ``flush_seconds`` make a part file. ``fmus`` are prebuilt FMUs
    (:func:`build_study_fmus`' result). Raises :class:`ConfigError` for a bad
    output directory or a refused resume.
    """
    from omr_codegen.fsutil import output_dir, scratch_directory
    from omr_codegen.study_analysis import publish_study

    root = output_dir(out_dir, DEFAULT_STUDY_DIR)
    t0 = time.perf_counter()
    with scratch_directory("study") as scratch:
        paths, digests = fmus or build_study_fmus(spec, Path(scratch), allow_uncertified)
        digest = study_digest(spec, digests)
        param_columns = [f"p.{name}" for name in spec.recorded]
        store = ResultStore(root, digest, spec.index_columns(), param_columns, force)
        with _study_directory(root):
            _check_outputs(root, force)
            mine, others = store.existing()
            intact, damaged = store.survey(mine)
            if damaged and not (resume and force):  # first: --resume --force also covers the rest
                raise ConfigError("--out", str(root), _damaged_parts(damaged))
            if others and not force:
                raise ConfigError("--out", str(root), f"a directory without results of another study ({len(others)} "
                                  f"part files of another study or version are in {PARTS}/; use another --out, or "
                                  "--force to replace them)")
            if intact and not resume:
                raise ConfigError("--out", str(root), f"a directory without finished samples of this study "
                                  f"({len(intact)} part files are there; pass --resume to complete it)")
            for part, _ in damaged:  # not the tool's intact output: --resume --force discards them
                try:
                    part.unlink()
                except OSError as exc:
                    raise ConfigError("--out", str(part), f"a part file the tool can delete ({exc.strerror})") \
                        from None
            previous = store.load(intact)
            done_rows = previous.to_pylist()
            labels = [r[0] for r in spec.runs]
            have: dict[int, set[str]] = {}
            for r in done_rows:
                have.setdefault(r["sample"], set()).add(r["run"])
            complete = {s for s, runs in have.items() if runs >= set(labels)}
            unique = {(r["sample"], r["run"]): r for r in done_rows if r["sample"] in complete}
            keep = list(unique.values())
            values = design(spec)
            pending = [i for i in range(spec.samples) if i not in complete]
            blobs = {hashlib.sha256(p.read_bytes()).hexdigest(): p.read_bytes() for p in paths.values()}
            sha = {role: hashlib.sha256(p.read_bytes()).hexdigest() for role, p in paths.items()}
            job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
                      spec.rac_velocity, sha["plant"],
                      tuple((label, ctl, gs, sha["rac"] if ctl == "rac" else sha[f"pofc:{gs}"])
                            for label, ctl, gs in spec.runs), spec.scenario.sensing)
            bar = Progress(spec.samples, len(complete), progress)
            size = batch or max(8, math.ceil(spec.samples / 100))
            buffer: list[dict] = []
            last = [time.monotonic()]

            def record(sample: int, rows: list[dict]) -> None:
                for row in rows:
                    row.update({c: float(v) for c, v in zip(param_columns, values[sample])})
                buffer.extend(rows)
                bar.update()
                if len(buffer) >= size * len(labels) or time.monotonic() - last[0] >= flush_seconds:
                    flush()

            def flush() -> None:
                # The rows leave the buffer before the write: an interrupt that lands as
                # the part's publication ends must not publish them a second time (an
                # interrupt before its commit loses them; --resume reruns those).
                rows = buffer[:]
                buffer.clear()
                last[0] = time.monotonic()
                if rows:
                    store.write(rows)
                    keep.extend(rows)

            try:
                if pending:
                    _execute(spec, job, values, pending, blobs, record, workers, scheduler, digest)
                flush()
            except BaseException:
                try:
                    flush()  # every finished sample is kept
                finally:
                    bar.close()
                raise
            bar.close()
            published, summary = publish_study(spec, store, keep, root, digest, digests, force=force)
    return StudyResult(root.resolve(), digest, list(published.files), len(pending), len(complete),
                       time.perf_counter() - t0, summary)


@contextlib.contextmanager
def _study_directory(root: Path) -> Iterator[None]:
    """Make ``root`` and ``root/parts/`` where missing and hold ``parts/``' lock while
    in the ``with``. On an exception (a refusal, a failure, Ctrl-C), every directory
    made here that is still empty is removed again, under the lock; nothing that was
    there before is. Raises :class:`ConfigError` (nothing made) for an ``--out``
    where no directory can be made, or whose ``parts`` is a file or a link."""
    from omr_codegen.fsutil import _Lock

    made = _make_directories(root)
    with _Lock(root / PARTS, "--out"):
        try:
            yield
        except BaseException:
            _remove_empty(made)
            raise


def _make_directories(root: Path) -> list[Path]:
    """Make ``root`` (and its missing parents) and ``root/parts/``; returns what was
    made, outermost first. Raises :class:`ConfigError` naming ``--out``, with nothing
    made, where that is not possible."""
    parts = root / PARTS
    missing = []
    here = root
    try:
        while not (here.exists() or here.is_symlink()) and here.parent != here:
            missing.append(here)
            here = here.parent
        if missing and not here.is_dir():
            kind = "a symbolic link to nothing" if here.is_symlink() and not here.exists() else "a file"
            raise ConfigError("--out", str(root), f"a directory the tool can make; {here} is {kind}, not a directory")
        if parts.is_symlink():
            raise ConfigError("--out", str(parts), "a real directory for the study's part files; it is a symbolic "
                              "link")
        if parts.exists() and not parts.is_dir():
            raise ConfigError("--out", str(parts), "a directory for the study's part files; a file of that name is "
                              "there, which the tool does not replace (move it away, or use another --out)")
        if not parts.exists():
            missing.insert(0, parts)
    except OSError as exc:  # a parent the tool may not look into
        raise ConfigError("--out", str(root), f"a directory the tool can make ({exc.strerror})") from None
    made: list[Path] = []
    for directory in reversed(missing):
        try:
            directory.mkdir()
        except OSError as exc:
            _remove_empty(made)
            raise ConfigError("--out", str(root), f"a directory the tool can make (making {directory}: "
                              f"{exc.strerror})") from None
        made.append(directory)
    return made


def _remove_empty(made: Sequence[Path]) -> None:
    """Remove the directories ``made`` (outermost first) that are empty, innermost first."""
    for directory in reversed(made):
        try:
            directory.rmdir()
        except OSError:  # not empty (kept), or gone
            pass


def _damaged_parts(damaged: Sequence[tuple[Path, str]]) -> str:
    """What a refusal over this study's damaged or unowned parts expects, and the
    options that discard them."""
    (first, why), n = damaged[0], len(damaged)
    more = f", and {n - 1} more {'is' if n == 2 else 'are'} damaged or not its own" if n > 1 else ""
    return (f"a directory whose part files of this study are intact and omr-codegen's own ({PARTS}/{first.name} "
            f"{why}{more}); pass --resume --force to delete {'it' if n == 1 else 'them'} and rerun "
            f"{'its' if n == 1 else 'their'} samples")


#: The files a study publishes at its end besides its parts (figures only where they apply).
FINAL_OUTPUTS = ("results.parquet", "summary.md", "summary.json", "study.toml", "ecdf.png", "paired.png",
                 "ecdf_meas.png", "paired_meas.png", "sensitivity.png")


def _check_outputs(root: Path, force: bool) -> None:
    """Refuse before any sample runs where the final publication would: a file among
    :data:`FINAL_OUTPUTS` that the tool did not write, that was edited since, or that
    another verb wrote (the same rules as :func:`omr_codegen.fsutil.publish`)."""
    from omr_codegen.fsutil import OwnershipError, _sha256, owned_files

    if force:
        return
    owned = owned_files(root)
    for name in FINAL_OUTPUTS:
        target = root / name
        if not (target.exists() or target.is_symlink()):
            continue
        entry = owned.get(name)
        if entry is None:
            raise OwnershipError(target)
        if target.is_symlink():
            raise OwnershipError(target, reason="was replaced by a symbolic link")
        if not entry.matches(_sha256(target)):
            raise OwnershipError(target, edited=True)
        if entry.stage and entry.stage != "study":
            raise OwnershipError(target, reason=f"was written by `omr-codegen {entry.stage}`, not study")


#: Most samples in one Dask task (see :func:`chunks`).
MAX_CHUNK = 8


def chunks(pending: Sequence[int], threads: int) -> list[list[int]]:
    """The ``pending`` samples in consecutive chunks, one Dask task each: about eight
    chunks for each of the cluster's ``threads``, at most :data:`MAX_CHUNK` samples a
    chunk. A task costs the scheduler and the client milliseconds of their own, which
    a 25-ms run would otherwise pay once per sample; eight chunks a thread still
    balance the load at the end, and a killed worker loses at most one chunk a thread
    (rerun by Dask). A sample's results do not depend on its chunk."""
    size = max(1, min(MAX_CHUNK, len(pending) // (8 * max(threads, 1))))
    return [list(pending[i:i + size]) for i in range(0, len(pending), size)]


def run_samples(job: Job, samples: Sequence[tuple[int, Mapping[str, float]]],
                blobs: Mapping[str, bytes]) -> list[tuple[int, list[dict]]]:
    """:func:`run_sample` for each ``(sample, parameters)`` of a chunk, in order."""
    return [(i, run_sample(job, i, params, blobs)) for i, params in samples]


def _execute(spec: StudySpec, job: Job, values: np.ndarray, pending: list[int], blobs: dict[str, bytes],
             record: Callable[[int, list[dict]], None], workers: int | None, scheduler: str | None,
             digest: str) -> None:
    """Run the ``pending`` samples, calling ``record(sample, rows)`` for each: as it
    finishes in this process (``workers = 0``), else for a chunk's samples in turn as
    that chunk's task finishes (:func:`chunks`)."""
    if workers == 0 and scheduler is None:
        for i in pending:
            record(i, run_sample(job, i, sample_parameters(spec, values[i]), blobs))
        return
    from distributed import as_completed

    client, cluster = _client(workers, scheduler)
    try:
        fmus = client.submit(_fmu_blobs, blobs, key=f"omr-study-fmus-{digest[:16]}", pure=False)
        threads = sum(client.nthreads().values())
        futures = [client.submit(run_samples, job, [(i, sample_parameters(spec, values[i])) for i in chunk], fmus,
                                 key=f"omr-study-{digest[:16]}-{chunk[0]}", pure=False)
                   for chunk in chunks(pending, threads)]
        for future, done in as_completed(futures, with_results=True):
            for i, rows in done:
                record(i, rows)
            future.release()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
