"""The open-loop scenario (issue 21, item 4): voltages in, no controller.

A scenario file with ``kind = "open-loop"`` replays a voltage sequence on the plant FMU
(``omr-codegen simulate --scenario FILE``, no ``--controller``) and records the log
that ``omr-codegen identify --log`` reads: ``t``, ``u1..uN`` (V, row k held over
``[t_k, t_k + T_s)``), ``phi1..phiN`` (rad, the motor-shaft angles at ``t_k``, before
the step) and ``x, y, theta`` (the true pose at ``t_k``, as an overhead camera would
give it). The file::

    kind = "open-loop"
    duration = 60.0            # s, at most the CSV's length (default: all of it)
    [input]
    csv = "experiment.csv"     # t,u1..uN (constant step), relative to this file
    [initial]                  # x0, y0, theta0, as a closed-loop scenario's
    [plant]                    # tau_coulomb, omega_coulomb, c_roll, v_roll, u_deadband (h_max)
    [sensing.encoders]         # optional: counts per motor turn, noise (counts, std)

``omr-codegen identify --design-experiment`` writes one (:mod:`omr_codegen.experiment`).
:func:`load_open_loop` reads it, :func:`run_open_loop` runs it on either master (the
native one through :func:`omr_codegen.native_master.replay`, FMPy's through
:class:`omr_codegen.cosim.Slave`: the same bits), :func:`log_csv` writes the log.
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from omr_codegen.errors import ConfigError
from omr_codegen.sensing import Encoders, load_sensing
from omr_codegen.spec import number, read_input_text, read_toml, refuse_unknown

__all__ = ["KIND", "OpenLoopScenario", "OpenLoopRun", "is_open_loop", "load_open_loop", "run_open_loop", "log_csv"]

#: The scenario kind this module runs (a scenario without ``kind`` is closed-loop).
KIND = "open-loop"

_TOP = {"kind", "duration", "input", "initial", "plant", "sensing"}


@dataclass(frozen=True)
class OpenLoopScenario:
    """A loaded open-loop scenario: ``u`` (n x N, V) at the step ``T_s`` (s) for
    ``duration`` (s, ``n T_s``); ``initial`` and ``plant`` as a closed-loop scenario's
    sections (start values of the plant FMU); ``encoders`` the log's quantisation (None:
    exact angles); ``seed`` the encoder noise's; ``name`` the file's stem; ``where`` it."""

    name: str
    T_s: float
    u: np.ndarray = field(repr=False)
    initial: dict[str, float]
    plant: dict[str, float]
    encoders: Encoders | None
    seed: int
    where: str
    csv_sha256: str

    @property
    def duration(self) -> float:
        return round(len(self.u) * self.T_s, 9)

    @property
    def payload(self) -> None:
        """No payload (what :func:`omr_codegen.scenarios.check_plant_step` asks of a scenario)."""
        return None

    def plant_parameters(self) -> dict[str, float]:
        """Start values for the plant FMU: the initial posture and the effects."""
        return {**self.initial, **self.plant}

    def digest(self) -> str:
        """SHA-256 of everything that shapes the log (the voltages, step, plant, encoders), not where it was read."""
        import json

        content = {"kind": KIND, "T_s": self.T_s, "u": hashlib.sha256(np.ascontiguousarray(self.u).tobytes()).hexdigest(),
                   "initial": self.initial, "plant": self.plant, "seed": self.seed,
                   "encoders": vars(self.encoders) if self.encoders is not None else None}
        return hashlib.sha256(json.dumps(content, sort_keys=True).encode()).hexdigest()


def is_open_loop(name_or_path: str | Path) -> bool:
    """Does ``name_or_path`` name a scenario file (not a shipped name) whose ``kind`` is
    ``"open-loop"``? False for anything that is not a readable TOML file (the
    closed-loop loader then says what is wrong with it)."""
    from omr_codegen.scenarios import names_a_file

    if not names_a_file(name_or_path):
        return False
    try:
        table, _, _ = read_toml(Path(name_or_path), "", "--scenario")
    except ConfigError:
        return False
    return table.get("kind") == KIND


def _voltages(path: Path, where: str) -> tuple[float, np.ndarray, str]:
    """The voltage CSV ``path``: header ``t,u1..uN``, a constant step. Returns
    ``(T_s, u, sha256)``; raises :class:`ConfigError` naming ``input.csv`` and the row."""
    try:
        text = read_input_text(path, "input.csv", "CSV file")
    except ConfigError as exc:
        raise ConfigError(exc.field, exc.value, exc.expected, where) from None
    rows = [r for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    header = [c.strip() for c in rows[0]] if rows else []
    count = len(header) - 1
    if count < 1 or header != ["t", *(f"u{i}" for i in range(1, count + 1))]:
        raise ConfigError("input.csv", str(path), f"a CSV whose header is t,u1,...,uN (it is {','.join(header)[:60]!r})",
                          where)
    values = np.empty((len(rows) - 1, count + 1))
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != count + 1:
            raise ConfigError(f"input.csv row {i}", f"{len(row)} fields", f"{count + 1} fields", where)
        for j, cell in enumerate(row):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v) or abs(v) > 1e6:
                raise ConfigError(f"input.csv {header[j]} at row {i}", cell.strip()[:40], "a finite number of "
                                  "magnitude <= 1e6", where)
            values[i - 2, j] = v
    if len(values) < 2:
        raise ConfigError("input.csv", f"{len(values)} rows", "at least two rows", where)
    t = values[:, 0]
    if t[0] != 0:
        raise ConfigError("input.csv t at row 2", t[0], "0 (the run starts at t = 0)", where)
    T_s = float((t[-1] - t[0]) / (len(t) - 1))
    off = np.flatnonzero(np.abs(np.diff(t) - T_s) > 1e-6 * T_s + 1e-12)
    if T_s <= 0 or off.size:
        k = int(off[0]) if off.size else 0
        raise ConfigError(f"input.csv t at row {k + 3}", float(t[k + 1]), f"a constant step ({T_s:g} s on average) "
                          "with times increasing", where)
    return T_s, values[:, 1:], hashlib.sha256(text.encode()).hexdigest()


def load_open_loop(path: str | Path) -> OpenLoopScenario:
    """Load the open-loop scenario file ``path`` (see the module docstring). Raises
    :class:`ConfigError` naming the key for anything missing, unknown or out of range
    (the sections share the closed-loop scenario's ranges,
    :func:`omr_codegen.scenarios.scenario_bounds`)."""
    from omr_codegen.scenarios import _SECTIONS, section_numbers

    p = Path(path)
    table, _, where = read_toml(p, "", "--scenario")
    if table.get("kind") != KIND:
        raise ConfigError("kind", table.get("kind", "<missing>"), f'"{KIND}"', where)
    refuse_unknown(table, _TOP, where)
    source = table.get("input")
    if not isinstance(source, dict):
        raise ConfigError("[input]", source if source is not None else "<missing>", "a table with csv = FILE (t,u1..uN)",
                          where)
    refuse_unknown(source, {"csv"}, where, "input.")
    raw = source.get("csv")
    if not isinstance(raw, str) or not raw:
        raise ConfigError("input.csv", raw if raw is not None else "<missing>", "a CSV file name (t,u1..uN), "
                          "relative to the scenario file", where)
    csv_path = Path(raw) if Path(raw).is_absolute() else p.parent / raw
    T_s, u, sha = _voltages(csv_path, where)
    sections: dict[str, dict[str, float]] = {}
    for section in ("initial", "plant"):
        sub = table.get(section)
        if not isinstance(sub, dict):
            raise ConfigError(f"[{section}]", sub if sub is not None else "<missing>", "a table", where)
        sections[section] = section_numbers(sub, section, _SECTIONS[section], where)
    if "duration" in table:
        duration = number(table, "duration", where, maximum=len(u) * T_s * (1 + 1e-9))
        n = int(round(duration / T_s))
        if n < 1:
            raise ConfigError("duration", duration, f"at least one step of T_s = {T_s:g} s", where)
        u = u[:n]
    sensing = load_sensing(table.get("sensing"), where)
    if sensing.vision is not None:
        raise ConfigError("[sensing.vision]", "a table", "no vision in an open-loop scenario (its log carries the "
                          "true pose as x, y, theta)", where)
    if sensing.encoders is not None and sensing.encoders.delay:
        raise ConfigError("sensing.encoders.delay", sensing.encoders.delay, "0 in an open-loop scenario (the log's "
                          "angles are those at their samples)", where)
    return OpenLoopScenario(name=p.stem, T_s=T_s, u=np.ascontiguousarray(u), initial=sections["initial"],
                            plant=sections["plant"], encoders=sensing.encoders, seed=sensing.seed, where=where,
                            csv_sha256=sha)


@dataclass(frozen=True)
class OpenLoopRun:
    """An open-loop run: ``t`` (n,), ``u`` (n x N), ``phi`` (n x N, as the encoders read
    them) and ``pose`` (n x 3, true), each at the start of its step."""

    t: np.ndarray
    u: np.ndarray
    phi: np.ndarray
    pose: np.ndarray


def run_open_loop(scenario: OpenLoopScenario, plant_fmu: Any, master: str = "native",
                  parameters: Mapping[str, float] | None = None) -> OpenLoopRun:
    """Replay ``scenario``'s voltages on the plant FMU (a path, or an open
    :class:`~omr_codegen.native_master.NativeSlave`; ``master`` "native" or "fmpy",
    the same bits), its ``parameters`` (the robot's true values, say) put over the
    scenario's start values. Raises :class:`ConfigError` for a CSV of another motor
    count than the plant's, and :class:`~omr_codegen.errors.FmuError` when the FMU
    refuses a call."""
    from omr_codegen.cosim import MASTERS, Slave, _native, fmu_errors, motor_ports
    from omr_codegen.errors import FmuError
    from omr_codegen.fmu.spec import POSE, shaft_names
    from omr_codegen.native_master import NativeFailure, NativeSlave, replay

    if master not in MASTERS:
        raise ConfigError("--master", master, " or ".join(MASTERS))
    params = {**scenario.plant_parameters(), **dict(parameters or {})}
    count = scenario.u.shape[1]
    opened = not isinstance(plant_fmu, NativeSlave) and master == "native"
    plant = _native(plant_fmu, "plant") if opened else plant_fmu
    try:
        if master == "native" or isinstance(plant, NativeSlave):
            motors = motor_ports(plant)
            _check_motors(scenario, motors)
            outputs = [*shaft_names(count), *POSE]
            try:
                y = replay(plant, scenario.u, scenario.T_s, outputs, params, reset=not opened)
            except NativeFailure as failure:
                raise FmuError(plant.path.name, failure.time, failure.function, plant.last_error()) from None
        else:
            with Slave(plant_fmu, "plant") as slave:
                motors = motor_ports(slave)
                _check_motors(scenario, motors)
                outputs = [*shaft_names(count), *POSE]
                y = np.zeros((len(scenario.u) + 1, len(outputs)))
                with fmu_errors(slave, 0.0, "initialization"):
                    slave.initialize(params)
                for k, row in enumerate(scenario.u):
                    t = k * scenario.T_s
                    with fmu_errors(slave, t, "step"):
                        y[k] = slave.get(outputs)
                        slave.set(dict(zip(motors, row)))
                        slave.fmu.doStep(t, scenario.T_s)
                y[-1] = slave.get(outputs)
    finally:
        if opened:
            plant.close()
    phi, pose = y[:-1, :count], y[:-1, count:]
    if scenario.encoders is not None:
        per_rad = scenario.encoders.counts / (2 * np.pi)
        reading = phi * per_rad
        if scenario.encoders.noise:
            reading = reading + scenario.encoders.noise * np.random.default_rng(scenario.seed).standard_normal(phi.shape)
        phi = np.floor(reading) / per_rad
    t = np.arange(len(scenario.u)) * scenario.T_s
    return OpenLoopRun(t=t, u=scenario.u, phi=phi, pose=pose)


def _check_motors(scenario: OpenLoopScenario, motors: list[str]) -> None:
    if len(motors) != scenario.u.shape[1]:
        raise ConfigError("input.csv", f"{scenario.u.shape[1]} voltage columns", f"{len(motors)} (the plant's motors, "
                          f"{', '.join(motors)})", scenario.where)


def log_csv(run: OpenLoopRun) -> str:
    """The log as ``identify --log`` reads it: ``t, u1..uN, phi1..phiN, x, y, theta``,
    t to 1 ns, voltages to 1 uV, angles and pose to 12 significant digits."""
    count = run.u.shape[1]
    header = ["t", *(f"u{i}" for i in range(1, count + 1)), *(f"phi{i}" for i in range(1, count + 1)),
              "x", "y", "theta"]
    lines = [",".join(header)]
    for k in range(len(run.t)):
        cells = [f"{run.t[k]:.9g}", *(f"{v:.6f}" for v in run.u[k]), *(f"{v:.12g}" for v in run.phi[k]),
                 *(f"{v:.12g}" for v in run.pose[k])]
        lines.append(",".join(cells))
    return "\n".join(lines) + "\n"
