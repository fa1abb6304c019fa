"""Random FMI 2.0 call sequences against the FMUs, legal and illegal (issue 6).

Each sequence drives one instance with calls drawn at random: in and out of order,
unknown value references, NaN and huge inputs (beyond a controller's declared input
range), zero, negative and NaN step sizes, parameters out of their bounds, FMU states
taken from a second instance (refused: an instance accepts only its own), reset
mid-run, unknown log categories, Model Exchange and serialisation calls. A Python
mirror of the FMI 2.0 state machine (built from the same FmuSpec the C is rendered
from) says which calls must succeed. Properties:

- every call returns what the mirror expects (fmi2OK or fmi2Error), and never crashes;
- every fmi2Error comes with a log message of status error;
- refused calls have no effect: replaying only the accepted calls on a fresh instance
  ends with the same values, bit for bit.

Run as a script (a crash then fails the calling test, not the test process):
    python tests/fmi_fuzz.py BUILD_DIR --sequences 200 --seed 1
It prints one JSON line with the counts.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import math
import random
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path

from fmpy.fmi1 import FMICallException

from omr_codegen.cosim import Slave
from omr_codegen.fmu import MAX_STEPS_PER_CALL, fmu_specs
from omr_codegen.spec import load_controller, load_robot

OK, ERROR = 0, 3
TIME_ULPS, TIME_RTOL = 4.0, 1e-6  # omr_fmu.h's OMR_TIME_ULPS and OMR_TIME_RTOL
INST, INIT, STEP, TERM, FAIL = "instantiated", "initialization", "step", "terminated", "error"

#: The calls a sequence draws from, and how often (state restores are rare so that most
#: sequences can be replayed).
OPS, WEIGHTS = zip(*{
    "setup": 3, "enter": 4, "exit": 4, "set": 12, "get": 4, "step": 14, "terminate": 1, "reset": 1,
    "getstate": 1, "setstate": 0.5, "setdonor": 0.3, "freestate": 0.5, "logging": 1, "integer": 1,
    "model_exchange": 1, "serialize": 1,
}.items())


@dataclass
class Mirror:
    """What the FMU's state should be."""

    spec: object
    state: str = INST
    time: float = 0.0
    start: float = 0.0
    values: dict = field(default_factory=dict)
    sample: int = 0  # the controllers' next sample index

    def reset(self) -> None:
        self.state, self.time, self.start, self.sample = INST, 0.0, 0.0, 0
        self.values = {v.name: v.start for v in self.spec.variables if v.start is not None}

    def copy(self) -> dict:
        return {"state": self.state, "time": self.time, "start": self.start, "values": dict(self.values),
                "sample": self.sample}

    def restore(self, snap: dict) -> None:
        self.state, self.time, self.start = snap["state"], snap["time"], snap["start"]
        self.values, self.sample = dict(snap["values"]), snap["sample"]

    def tol(self, t: float) -> float:
        """omr_fmu.h's omr_time_tol at time t: 4 ulps, or 1e-6 of T_s (h_max for the plant)."""
        unit = self.values["h_max" if self.spec.kind == "plant" else "T_s"]
        return max(TIME_ULPS * math.ulp(max(abs(t), abs(self.start))), TIME_RTOL * unit)

    def time_cmp(self, a: float, b: float) -> int:
        """omr_fmu.h's omr_time_cmp: -1, 0 or +1 as a is before, at or after b."""
        tol = self.tol(max(abs(a), abs(b)))
        da, db = a - self.start, b - self.start
        return -1 if da < db - tol else (1 if da > db + tol else 0)

    def samples_in(self, t: float, h: float) -> int:
        """How many controller samples a step over [t, t + h) executes (sample k at the
        offset k T_s from the start, omr_sample_cmp)."""
        ts, k, end = self.values["T_s"], self.sample, t + h
        while end - self.start > k * ts + self.tol(end):
            k += 1
        return k - self.sample

    def too_many_substeps(self, h: float) -> bool:
        """Would the plant need more RK4 substeps than one doStep may take?"""
        return self.spec.kind == "plant" and h / self.values["h_max"] > MAX_STEPS_PER_CALL

    def params_valid(self) -> bool:
        for v in self.spec.variables:
            if v.causality != "parameter":
                continue
            if not in_bounds(v, self.values[v.name]):
                return False
        return self.spec.kind != "plant" or self.layout_drivable()

    def layout_drivable(self) -> bool:
        """model_plant.c's layout check (spec.check_layout's): the normalised wheel
        Jacobian of the geometry parameters has rank 3."""
        import numpy as np

        count = len(self.spec.motors)
        wheels = [[self.values[f"wheel{i}_{k}"] for k in ("x", "y", "heading", "roller")] for i in range(1, count + 1)]
        reach = max(math.hypot(x, y) for x, y, _, _ in wheels) or 1.0
        rows = []
        for x, y, heading, roller in wheels:
            tx = math.cos(heading) - math.tan(roller) * math.sin(heading)
            ty = math.sin(heading) + math.tan(roller) * math.cos(heading)
            row = np.array([tx, ty, (tx * -y + ty * x) / reach])
            rows.append(row / np.linalg.norm(row))
        sv = np.linalg.svd(np.array(rows), compute_uv=False)
        return int((sv > 1e-9 * sv[0]).sum()) == 3


def in_bounds(var, x: float) -> bool:
    """Finite and within the variable's declared (inclusive) bounds."""
    lo = -math.inf if var.minimum is None else var.minimum
    hi = math.inf if var.maximum is None else var.maximum
    return math.isfinite(x) and lo <= x <= hi


def call(slave: Slave, fn, *args) -> int:
    try:
        fn(*args)
        return OK
    except FMICallException as exc:
        return exc.status


def random_value(rng: random.Random, var) -> float:
    pick = rng.random()
    if pick < 0.55:
        if var.causality != "parameter":
            return rng.uniform(-2, 2)
        return var.start * rng.uniform(0.5, 2.0) if var.start else rng.uniform(0.0, 0.01)
    return rng.choice([0.0, -1.0, float("nan"), float("inf"), -float("inf"), 1e300, 2e6, 5e-324, 1e-3])


def one_sequence(fmu: Path, spec, rng: random.Random, length: int, donor_snapshot) -> dict:
    """Run one random sequence; returns counts and the accepted calls for the replay."""
    mirror = Mirror(spec)
    mirror.reset()
    names = [v.name for v in spec.variables]
    accepted: list[tuple] = []
    counts = {"calls": 0, "refused": 0, "diverged": 0}
    used_states = False  # a restored FMU state (or a divergence) makes the sequence not replayable
    with Slave(fmu, "fuzz") as s:
        snapshots: list = []
        mirror_snaps: list = []
        for _ in range(length):
            op = rng.choices(OPS, WEIGHTS)[0]
            before = sum(1 for st, _ in s.messages if st >= ERROR)
            if op == "setup":
                t0 = rng.choice([0.0, 0.0, 1.5, float("nan")])
                expect = OK if mirror.state == INST and math.isfinite(t0) else ERROR
                got = call(s, lambda: s.fmu.setupExperiment(startTime=t0))
                if got == OK:
                    mirror.start = mirror.time = t0
                args = (t0,)
            elif op == "enter":
                expect = OK if mirror.state == INST else ERROR
                got = call(s, s.fmu.enterInitializationMode)
                if got == OK:
                    mirror.state = INIT
                args = ()
            elif op == "exit":
                expect = OK if mirror.state == INIT and mirror.params_valid() else ERROR
                got = call(s, s.fmu.exitInitializationMode)
                if got == OK:
                    mirror.state, mirror.sample = STEP, 0
                args = ()
            elif op == "set":
                if rng.random() < 0.1:
                    vr, var = 10_000 + rng.randrange(100), None
                else:
                    var = rng.choice(spec.variables)
                    vr = names.index(var.name)
                value = random_value(rng, var) if var else 1.0
                legal = mirror.state in (INST, INIT, STEP) and var is not None and (
                    (var.causality == "input" and in_bounds(var, value)) or
                    (var.causality == "parameter" and mirror.state in (INST, INIT)))
                expect = OK if legal else ERROR
                got = call(s, s.fmu.setReal, [vr], [value])
                if got == OK:
                    mirror.values[var.name] = value
                args = (vr, value)
            elif op == "get":
                vrs = [rng.randrange(len(names)) for _ in range(rng.randint(1, 4))]
                if rng.random() < 0.1:
                    vrs.append(len(names) + 7)
                legal = mirror.state in (INIT, STEP, TERM, FAIL) and all(v < len(names) for v in vrs)
                expect = OK if legal else ERROR
                got = call(s, s.fmu.getReal, vrs)
                args = (vrs,)
            elif op == "step":
                h = rng.choice([0.01, 0.01, 0.01, 0.005, 0.0, -0.01, float("nan")])
                t = mirror.time if rng.random() < 0.85 else mirror.time + rng.choice([0.5, -0.01])
                legal = mirror.state == STEP and math.isfinite(h) and h > 0 and mirror.time_cmp(t, mirror.time) == 0
                legal = legal and not mirror.too_many_substeps(h)  # refused, no effect
                samples = mirror.samples_in(t, h) if legal and spec.kind != "plant" else 0
                fails = False  # inputs beyond a controller's range are refused when set
                expect = OK if legal else ERROR
                got = call(s, s.fmu.doStep, t, h)
                if legal and spec.kind == "plant" and got == ERROR and "non-finite" in s.messages[-1][1]:
                    # Valid but extreme parameters can make the fixed-step RK4 diverge:
                    # it must be reported as fmi2Error with a log line, as it was.
                    expect, fails = ERROR, True
                    counts["diverged"] += 1
                if got == OK:
                    mirror.time = t + h
                    mirror.sample += samples
                elif fails:
                    mirror.state = FAIL
                    used_states = True  # this refusal changed the state: not replayable
                args = (t, h)
            elif op == "terminate":
                expect = OK if mirror.state == STEP else ERROR
                got = call(s, s.fmu.terminate)
                if got == OK:
                    mirror.state = TERM
                args = ()
            elif op == "reset":
                expect = OK
                got = call(s, s.fmu.reset)
                if got == OK:
                    mirror.reset()
                args = ()
            elif op == "getstate":
                expect = OK
                holder: list = []
                got = call(s, lambda: holder.append(s.fmu.getFMUstate()))
                if got == OK:
                    snapshots.append(holder[0])
                    mirror_snaps.append(mirror.copy())
                args = (len(snapshots) - 1,)
            elif op in ("setstate", "setdonor"):
                if op == "setdonor":
                    state, snap = donor_snapshot
                elif snapshots:
                    k = rng.randrange(len(snapshots))
                    state, snap = snapshots[k], mirror_snaps[k]
                else:
                    continue
                if state is None:
                    continue
                expect = ERROR if op == "setdonor" else OK
                got = call(s, s.fmu.setFMUstate, state)
                if got == OK:
                    mirror.restore(snap)
                    used_states = True
                args = (op, snapshots.index(state) if state in snapshots else -1)
            elif op == "freestate":
                if not snapshots:
                    continue
                k = rng.randrange(len(snapshots))
                expect = OK
                got = call(s, s.fmu.freeFMUstate, snapshots[k])
                snapshots.pop(k)
                mirror_snaps.pop(k)
                args = (k,)
            elif op == "logging":
                cats = rng.choice([["logStatusError"], ["logAll"], [], ["nonsense"]])
                expect = ERROR if "nonsense" in cats else OK
                got = call(s, s.fmu.setDebugLogging, rng.random() < 0.5, cats)
                args = (cats,)
            elif op == "integer":
                vrs = [rng.randrange(5)] if rng.random() < 0.8 else []
                expect = ERROR if vrs else OK
                got = call(s, s.fmu.getInteger, vrs)
                args = (vrs,)
            elif op == "model_exchange":
                fn = getattr(s.fmu.dll, rng.choice(["fmi2EnterEventMode", "fmi2EnterContinuousTimeMode"]))
                fn.argtypes, fn.restype = [ctypes.c_void_p], ctypes.c_int
                expect, got = ERROR, fn(s.fmu.component)
                args = ()
            else:  # serialize
                size = ctypes.c_size_t()
                fn = s.fmu.dll.fmi2SerializedFMUstateSize
                fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(ctypes.c_size_t)]
                fn.restype = ctypes.c_int
                expect, got = ERROR, fn(s.fmu.component, None, ctypes.byref(size))
                args = ()
            counts["calls"] += 1
            if got != expect:
                raise AssertionError(f"{fmu.name}: {op}{args} returned {got}, expected {expect} "
                                     f"(mirror state {mirror.state}); log: {s.messages[-3:]}")
            if got == ERROR:
                counts["refused"] += 1
                after = sum(1 for st, _ in s.messages if st >= ERROR)
                if after <= before:
                    raise AssertionError(f"{fmu.name}: {op}{args} returned fmi2Error without a log message")
            elif op not in ("getstate", "setstate", "setdonor", "freestate", "logging", "integer", "get"):
                accepted.append((op, args))
        final = _observe(s, mirror, names)
        for state in snapshots:
            s.fmu.freeFMUstate(state)
    return {"counts": counts, "accepted": accepted, "final": final, "used_states": used_states}


def _observe(s: Slave, mirror: Mirror, names: list[str]):
    if mirror.state not in (INIT, STEP, TERM):
        return None
    return s.fmu.getReal(list(range(len(names))))


def replay(fmu: Path, accepted: list[tuple], names: list[str]):
    """Replay only the accepted state-changing calls on a fresh instance."""
    mirror_state = INST
    with Slave(fmu, "replay") as s:
        for op, args in accepted:
            if op == "setup":
                s.fmu.setupExperiment(startTime=args[0])
            elif op == "enter":
                s.fmu.enterInitializationMode()
                mirror_state = INIT
            elif op == "exit":
                s.fmu.exitInitializationMode()
                mirror_state = STEP
            elif op == "set":
                s.fmu.setReal([args[0]], [args[1]])
            elif op == "step":
                s.fmu.doStep(*args)
            elif op == "terminate":
                s.fmu.terminate()
                mirror_state = TERM
            elif op == "reset":
                s.fmu.reset()
                mirror_state = INST
        if mirror_state not in (INIT, STEP, TERM):
            return None
        return s.fmu.getReal(list(range(len(names))))


def donor(fmu: Path):
    """A second instance of the same FMU, initialized, and its state snapshot."""
    s = Slave(fmu, "donor")
    s.initialize()
    state = s.fmu.getFMUstate()
    spec_state = {"state": STEP, "time": 0.0, "start": 0.0, "values": None, "sample": 0}
    return s, state, spec_state


def _bits(values):
    """Values as their bit patterns (so NaN equals NaN)."""
    return None if values is None else [struct.pack("<d", v) for v in values]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("build_dir")
    parser.add_argument("--sequences", type=int, default=100)
    parser.add_argument("--length", type=int, default=40)
    parser.add_argument("--cycles", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    specs = {s.role: s for s in fmu_specs(load_robot(), load_controller())}
    summary = {"sequences": 0, "calls": 0, "refused": 0, "diverged": 0, "replays": 0, "cycles": 0}
    for identifier, spec in specs.items():
        fmu = Path(args.build_dir) / f"{spec.identifier}.fmu"
        names = [v.name for v in spec.variables]
        host, state, snap = donor(fmu)
        snap["values"] = {v.name: v.start for v in spec.variables if v.start is not None}
        try:
            for _ in range(args.sequences):
                result = one_sequence(fmu, spec, rng, args.length, (state, snap))
                summary["sequences"] += 1
                summary["calls"] += result["counts"]["calls"]
                summary["refused"] += result["counts"]["refused"]
                summary["diverged"] += result["counts"]["diverged"]
                if not result["used_states"]:
                    again = replay(fmu, result["accepted"], names)
                    if _bits(again) != _bits(result["final"]):
                        raise AssertionError(f"{identifier}: replay of the accepted calls differs: "
                                             f"{again} != {result['final']}")
                    summary["replays"] += 1
        finally:
            host.fmu.freeFMUstate(state)
            host.close()
        for _ in range(args.cycles):
            with Slave(fmu, "cycle") as s:
                s.initialize()
                s.fmu.doStep(0.0, 0.01)
            summary["cycles"] += 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).parent))
    raise SystemExit(main())
