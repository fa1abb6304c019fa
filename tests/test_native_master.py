"""The native co-simulation master (omr_codegen.native_master, csrc/omr_master.c) against
FMPy's, the reference: the same trajectories bit for bit (with and without sensing),
the same error lines, instances reused as a study reuses them. Every example robot's
bit-for-bit comparison is in test_layout_pipeline.py (it builds their FMUs), the win64
build under wine in test_win64.py."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omr_codegen import native_master
from omr_codegen.cosim import Slave, closed_loop, master_of, simulate
from omr_codegen.errors import ConfigError, FmuError
from omr_codegen.native_master import NativeSlave
from omr_codegen.scenarios import load_scenario
from omr_codegen.sensing import Encoders, Sensing, Vision


@pytest.fixture(scope="module")
def fmus(default_fmus):
    return default_fmus


def same_bits(a, b) -> bool:
    """Are two runs' records the same, column for column and bit for bit?"""
    names = a.data.dtype.names
    return names == b.data.dtype.names and all(
        np.array_equal(a.data[n].view(np.uint64), b.data[n].view(np.uint64)) for n in names)


def both(fmus, controller: str, scenario="circle", **options):
    sc = load_scenario(scenario)
    args = (fmus["omr_plant"], fmus[f"omr_{controller}"], controller, sc.reference, sc.duration,
            sc.plant_parameters(True))
    return (closed_loop(*args, master="native", **options), closed_loop(*args, master="fmpy", **options))


@pytest.mark.parametrize("controller, rac_velocity", [("pofc", "exact"), ("rac", "exact"), ("rac", "differenced")])
def test_both_masters_give_the_same_bits(fmus, controller, rac_velocity):
    """The circle (30 s) and the lemniscate with its 70 kg payload at 60 s (the plant's
    step is split there), every signal at every sample."""
    for scenario in ("circle", "lemniscate"):
        native, reference = both(fmus, controller, scenario, rac_velocity=rac_velocity)
        assert same_bits(native, reference), (scenario, controller, rac_velocity)
        assert np.ptp(native["x"]) > 0.5  # it moved


SENSINGS = [
    Sensing(encoders=Encoders(counts=1024)),
    Sensing(encoders=Encoders(counts=512, delay=3, noise=0.7), seed=5),
    Sensing(vision=Vision()),
    Sensing(vision=Vision(rate=37.0, latency=0.0, noise_xy=0.002, noise_theta=0.01), seed=9),
    Sensing(vision=Vision(rate=250.0, latency=0.013, noise_xy=0.001)),
]


@pytest.mark.parametrize("sensing", SENSINGS, ids=lambda s: "-".join(f"{k}" for k in s.as_dict()))
def test_sensing_runs_in_c_with_the_same_draws(fmus, sensing):
    """Odometry (fsum, mid-sample heading, delay, reading noise) and camera frames
    (interpolated, held, noisy) are computed in C from NumPy's draws made beforehand:
    the measured pose, the commands and the trajectory are FMPy's bit for bit, for a
    study's stream too."""
    for controller, velocity in (("pofc", "exact"), ("rac", "differenced")):
        native, reference = both(fmus, controller, sensing=sensing, sensing_stream=(11,), rac_velocity=velocity)
        assert native.sensed and same_bits(native, reference), (controller, sensing)
        assert not np.array_equal(native["x_meas"], native["x"])  # the controller did not see the true pose


def test_the_noise_changes_with_the_stream(fmus):
    """Negative: another stream word draws other noise, so the bit-for-bit agreement
    above is not two masters ignoring it."""
    sensing = Sensing(encoders=Encoders(counts=1024, noise=0.7), seed=5)
    a, _ = both(fmus, "pofc", sensing=sensing, sensing_stream=(1,))
    b, _ = both(fmus, "pofc", sensing=sensing, sensing_stream=(2,))
    assert not np.array_equal(a["x_meas"], b["x_meas"])


def test_fsum_is_pythons(fmus):
    """The odometry's exact sum, against math.fsum on sums that cancel and that round
    half-way (the C master's own port of its algorithm)."""
    import ctypes

    lib = native_master.master_library()
    rng = np.random.default_rng(3)
    cases = [[1e-16, 1.0, 1e16], [1.0, 1e100, 1.0, -1e100], [0.1] * 10, [-0.0], [2.0**53, 1.0, 1e-300],
             [1e300, -1e300, 3.0, 1e-300]]
    cases += [list(rng.normal(size=int(rng.integers(1, 40))) * 10.0 ** rng.integers(-20, 20, 1)) for _ in range(400)]
    cases += [[float(x) for x in rng.choice([-1.0, 1.0], 9) * 2.0 ** rng.integers(-60, 60, 9)] for _ in range(400)]
    for terms in cases:
        a = np.array(terms, dtype=np.float64)
        got = lib.omr_master_fsum(a.ctypes.data_as(ctypes.c_void_p), len(a))
        assert got == math.fsum(terms) and math.copysign(1, got) == math.copysign(1, math.fsum(terms)), terms
    naive = np.array([1e-16, 1.0, 1e16])
    assert sum(naive.tolist()) != math.fsum(naive.tolist())  # the cases can tell an exact sum from a plain one


def test_reused_instances_give_a_fresh_run(fmus):
    """A study's pattern: one instance per FMU, reset (in C) and reused; the second run
    on the same instances is the first, and a fresh pair's, bit for bit."""
    sc = load_scenario("circle")
    fresh = simulate(sc, "pofc", fmus, master="native")
    with NativeSlave(fmus["omr_plant"]) as plant, NativeSlave(fmus["omr_pofc"]) as ctrl:
        runs = [closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, sc.plant_parameters(True))
                for _ in range(2)]
        other = closed_loop(plant, ctrl, "pofc", sc.reference, sc.duration, {**sc.plant_parameters(True), "m": 40.0})
    assert same_bits(runs[0], fresh) and same_bits(runs[1], fresh)
    assert not np.array_equal(other["x"], fresh["x"])  # the parameters did reach the reused plant


@pytest.mark.parametrize("parameters, when", [({"m": -35.0}, "initialization"),
                                              ({"m": 1e-9, "I_v": 1e-12, "I_0": 1e-12}, "mid-run")])
def test_an_fmu_error_is_the_same_line_from_both_masters(fmus, parameters, when):
    """An invalid parameter (refused at fmi2ExitInitializationMode) and a plant that
    diverges mid-run: the same FmuError (FMU, time, call, the FMU's message)."""
    sc = load_scenario("circle")
    lines = []
    for master in ("native", "fmpy"):
        with pytest.raises(FmuError) as info:
            closed_loop(fmus["omr_plant"], fmus["omr_pofc"], "pofc", sc.reference, sc.duration,
                        {**sc.plant_parameters(True), **parameters}, master=master)
        lines.append(info.value.line())
    assert lines[0] == lines[1], lines
    assert ("t = 0 s" in lines[0]) == (when == "initialization") and fmus["omr_plant"].name in lines[0]


def test_masters_are_named_and_not_mixed(fmus):
    with pytest.raises(ConfigError, match="--master"):
        master_of(None, None, "dymola")
    with NativeSlave(fmus["omr_plant"]) as plant, Slave(fmus["omr_pofc"]) as ctrl:
        assert master_of(plant, None, "fmpy") == "native"
        with pytest.raises(ConfigError, match="one master"):
            master_of(plant, ctrl)


def test_simulate_master_option(cli, tmp_path):
    """``simulate --master fmpy`` and the default (native) print the same figures and write
    the same CSV; an unknown master is one line, exit 2, nothing built."""
    out = {}
    for master in ("native", "fmpy"):
        r = cli("simulate", "--scenario", "circle", "--controller", "rac", "--master", master,
                "--out", str(tmp_path / master))
        assert r.code == 0, r.err
        out[master] = (r.out.replace(str(tmp_path / master), "DIR"), (tmp_path / master / "circle_rac.csv").read_bytes())
    assert out["native"] == out["fmpy"]
    r = cli("simulate", "--scenario", "circle", "--controller", "rac", "--master", "dymola")
    assert r.code == 2 and r.err.strip().count("\n") == 0 and "--master" in r.err and "native or fmpy" in r.err

