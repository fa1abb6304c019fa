"""The study engine: study files, sampling, execution on Dask (local and a real
scheduler with worker processes), streaming, resume, a killed worker, the analysis."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import procs
import psutil
import pyarrow.parquet as pq
import pytest

from omr_codegen.study import PARTS, build_study_fmus, design, load_study, run_sample, run_study, unit_design

BIN = Path(sys.executable).parent

SHORT_SCENARIO = """
duration = {duration}
[reference]
ax = 0.8
x_period = 30.0
ay = 0.8
y_period = 30.0
t_rotate = 0.5
rate = 0.35
[initial]
x0 = 0.8
y0 = 0.0
theta0 = 0.0
[plant]
tau_coulomb = 0.003
omega_coulomb = 1.0
c_roll = 0.02
v_roll = 0.001
u_deadband = 0.0
[windows]
steady = [{half}, {duration}]
"""

STUDY = """
samples = {samples}
seed = 7
sampler = "{sampler}"
scenario = "short.toml"
controllers = ["pofc", "rac"]
rac_velocity = "differenced"
[accuracy]
index = "MAE_xy"
window = "steady"
below = 0.004
[parameters.m]
distribution = "uniform"
low = 0.7
high = 1.3
relative = true
[parameters.c_roll]
distribution = "lognormal"
median = 0.02
sigma = 0.5
low = 0.005
high = 0.1
[parameters.tau_coulomb]
distribution = "normal"
mean = 0.003
std = 0.002
low = 0.0
high = 0.008
"""


def write_study(directory: Path, samples: int = 6, duration: float = 2.0, sampler: str = "sobol",
                extra: str = "") -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "short.toml").write_text(SHORT_SCENARIO.format(duration=duration, half=duration / 2))
    path = directory / "study.toml"
    path.write_text(STUDY.format(samples=samples, sampler=sampler) + extra)
    return path


@pytest.fixture(scope="module")
def study_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("study")


@pytest.fixture(scope="module")
def fmus(study_dir):
    """The FMUs of the test studies (one robot and controller), built once."""
    spec = load_study(write_study(study_dir / "build"))
    return build_study_fmus(spec, study_dir / "fmus")


def rows_of(root: Path) -> list[dict]:
    return pq.read_table(root / "results.parquet").to_pylist()


def same(a: list[dict], b: list[dict]) -> bool:
    """Row lists equal, NaN equal to NaN (an FMU error's indices)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if x.keys() != y.keys():
            return False
        for k in x:
            u, v = x[k], y[k]
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u) and math.isnan(v):
                continue
            if u != v:
                return False
    return True


# --------------------------------------------------------------------------- #
# The package
# --------------------------------------------------------------------------- #


def _package_imports() -> dict[str, set[str]]:
    """Each module of omr_codegen.study, with the modules of the package it imports
    (at the top or inside a function: either makes an arrow)."""
    import ast

    import omr_codegen.study

    root = Path(omr_codegen.study.__file__).parent
    graph: dict[str, set[str]] = {}
    for path in sorted(root.glob("*.py")):
        name = path.stem
        arrows = set()
        for node in ast.walk(ast.parse(path.read_text())):
            modules = [node.module or ""] if isinstance(node, ast.ImportFrom) else \
                [a.name for a in node.names] if isinstance(node, ast.Import) else []
            for module in modules:
                if module == "omr_codegen.study" or module.startswith("omr_codegen.study."):
                    arrows.add(module.removeprefix("omr_codegen.study").lstrip(".") or "__init__")
        graph[name] = arrows
    return graph


def test_the_study_package_has_one_way_arrows_and_small_modules():
    """No module of the package imports the package itself (its __init__ only
    re-exports) or takes part in an import cycle; none is over 900 lines; each opens
    with a docstring. A cycle would show as a module reachable from itself."""
    import omr_codegen.study

    graph = _package_imports()
    assert {"spec", "design", "worker", "executor", "store", "analysis", "figures", "summary", "run"} <= set(graph)
    assert all("__init__" not in arrows for name, arrows in graph.items() if name != "__init__"), graph

    def reachable(start: str) -> set[str]:
        seen, todo = set(), list(graph[start])
        while todo:
            here = todo.pop()
            if here not in seen:
                seen.add(here)
                todo.extend(graph.get(here, ()))
        return seen

    cycles = [name for name in graph if name in reachable(name)]
    assert not cycles, {name: graph[name] for name in cycles}
    assert graph["spec"] == set() and graph["store"] == set() and graph["analysis"] == set(), graph
    root = Path(omr_codegen.study.__file__).parent
    for path in root.glob("*.py"):
        text = path.read_text()
        assert len(text.splitlines()) <= 900, path.name
        assert text.startswith('"""'), path.name


# --------------------------------------------------------------------------- #
# Sampling
# --------------------------------------------------------------------------- #


@pytest.mark.parametrize("sampler", ["sobol", "lhs"])
def test_sampling_is_reproducible_and_stratified_in_every_parameter(tmp_path, sampler):
    """The same seed gives the same design; another seed another; every marginal is
    stratified (64 points: one in each 1/64 of every parameter's probability range),
    which is what space-filling buys over plain random sampling."""
    from scipy.stats import norm

    spec = load_study(write_study(tmp_path, samples=64, sampler=sampler))
    a, b = design(spec), design(spec)
    assert np.array_equal(a, b)
    assert not np.array_equal(unit_design(3, 64, sampler, 8), unit_design(3, 64, sampler, 7))
    m, c_roll, tau = (spec.distributions[j] for j in range(3))
    cdf = [
        (a[:, 0] / m.base - 0.7) / 0.6,
        (norm.cdf((np.log(a[:, 1]) - np.log(0.02)) / 0.5) - norm.cdf((np.log(0.005) - np.log(0.02)) / 0.5))
        / (norm.cdf((np.log(0.1) - np.log(0.02)) / 0.5) - norm.cdf((np.log(0.005) - np.log(0.02)) / 0.5)),
        (norm.cdf((a[:, 2] - 0.003) / 0.002) - norm.cdf((0 - 0.003) / 0.002))
        / (norm.cdf((0.008 - 0.003) / 0.002) - norm.cdf((0 - 0.003) / 0.002)),
    ]
    for u in cdf:
        assert sorted(np.floor(np.clip(u, 0, 1 - 1e-12) * 64).astype(int)) == list(range(64))
    assert np.all((a[:, 0] >= 0.7 * 35) & (a[:, 0] <= 1.3 * 35))
    assert np.all((a[:, 1] >= 0.005) & (a[:, 1] <= 0.1)) and np.all((a[:, 2] >= 0) & (a[:, 2] <= 0.008))


def test_truncated_distributions_match_scipy(tmp_path):
    """The inverse CDFs against SciPy's own truncated normal and log-normal."""
    from scipy.stats import lognorm, truncnorm

    spec = load_study(write_study(tmp_path))
    u = np.linspace(0.001, 0.999, 101)
    _, c_roll, tau = spec.distributions
    a, b = (0 - 0.003) / 0.002, (0.008 - 0.003) / 0.002
    assert np.allclose(tau.values(u), truncnorm.ppf(u, a, b, loc=0.003, scale=0.002), rtol=1e-9, atol=1e-12)
    dist = lognorm(s=0.5, scale=0.02)
    lo, hi = dist.cdf(0.005), dist.cdf(0.1)
    assert np.allclose(c_roll.values(u), dist.ppf(lo + u * (hi - lo)), rtol=1e-9)


# --------------------------------------------------------------------------- #
# The study file
# --------------------------------------------------------------------------- #


def test_mismatch_sets_the_plant_base_and_the_controllers_keep_the_nominal_robot(tmp_path):
    true = tmp_path / "true_robot.toml"
    true.write_text((Path(__file__).parents[1] / "src/omr_codegen/data/robot.toml").read_text()
                    .replace("m = 35.0", "m = 40.0"))
    spec = load_study(write_study(tmp_path, extra='[mismatch]\nrobot = "true_robot.toml"\n'
                                  "factors = { I_v = 1.5, b_0 = 2.0 }\n"))
    assert spec.robot.m == 35.0 and spec.robot.I_v == 1.35
    assert spec.plant_base["m"] == 40.0 and spec.plant_base["I_v"] == pytest.approx(1.35 * 1.5)
    assert spec.plant_base["b_0"] == pytest.approx(3e-4) and spec.plant_base["c_roll"] == 0.02
    m = spec.distributions[0]
    assert m.base == 40.0 and np.all(design(spec)[:, 0] >= 0.7 * 40.0)


def test_a_wheel_distance_moves_its_contact_point_along_the_ray_of_the_true_robot(tmp_path):
    """wheel2_distance puts wheel 2's contact point at the drawn distance on the ray
    through the plant's true point (here moved off the nominal one by mismatch factors,
    so the nominal angle would be wrong); x and y are recomputed from the recorded
    distance independently (cos and sin of the polar angle); the other wheels stay."""
    from omr_codegen.lower import plant_start_values
    from omr_codegen.study import sample_parameters

    spec = load_study(write_study(tmp_path, samples=16, extra="[parameters.wheel2_distance]\n"
                                  'distribution = "uniform"\nlow = 0.95\nhigh = 1.05\nrelative = true\n'
                                  "[mismatch]\nfactors = { wheel2_x = 1.2, wheel2_y = 0.9 }\n"))
    nominal = plant_start_values(spec.robot)
    x0, y0 = 1.2 * nominal["wheel2_x"], 0.9 * nominal["wheel2_y"]
    angle, d0 = math.atan2(y0, x0), math.hypot(x0, y0)
    assert spec.recorded == ["m", "c_roll", "tau_coulomb", "wheel2_distance"]
    assert spec.distributions[3].base == pytest.approx(d0, rel=1e-15)
    values = design(spec)
    assert np.array_equal(values, design(spec))
    d = values[:, 3]
    assert np.all((d >= 0.95 * d0) & (d <= 1.05 * d0)) and len(set(d)) == 16
    for row in values:
        params = sample_parameters(spec, row)
        assert "wheel2_distance" not in params  # not a parameter of the plant FMU
        assert params["wheel2_x"] == pytest.approx(row[3] * math.cos(angle), rel=1e-14)
        assert params["wheel2_y"] == pytest.approx(row[3] * math.sin(angle), rel=1e-14)
        for name in ("wheel1_x", "wheel1_y", "wheel3_x", "wheel3_y", "wheel2_heading"):
            assert params[name] == nominal[name]


def test_wheel_distance_gives_every_wheel_its_own_dimension(tmp_path):
    """[parameters.wheel_distance] stands for wheel1_distance .. wheel3_distance in its
    place, three independent dimensions of the design: each is stratified on its own
    (64 Sobol points, one in each 1/64 of the range), no two are alike, and an
    absolute range is the same for every wheel."""
    spec = load_study(write_study(tmp_path, samples=64, extra="[parameters.wheel_distance]\n"
                                  'distribution = "uniform"\nlow = 0.182\nhigh = 0.202\n'))
    names = ["m", "c_roll", "tau_coulomb", "wheel1_distance", "wheel2_distance", "wheel3_distance"]
    assert [d.name for d in spec.distributions] == names and spec.recorded == names
    values = design(spec)
    assert np.array_equal(values, design(load_study(tmp_path / "study.toml")))
    wheels = values[:, 3:]
    for j in range(3):
        u = (wheels[:, j] - 0.182) / 0.02
        assert sorted(np.floor(np.clip(u, 0, 1 - 1e-12) * 64).astype(int)) == list(range(64))
    assert not np.array_equal(wheels[:, 0], wheels[:, 1]) and not np.array_equal(wheels[:, 1], wheels[:, 2])
    assert abs(np.corrcoef(wheels.T)[np.triu_indices(3, 1)]).max() < 0.3


def test_a_tie_takes_its_targets_draw_and_is_no_dimension(tmp_path):
    """k_b same_as k_t, with k_t relative: k_b is the same factor on its own base, on
    every sample; wheel3_distance same_as wheel1_distance (absolute): the same value.
    The ties are recorded but add no dimension: the other draws are those of the same
    file without them, and the analysis's sensitivity has no entry for a tie."""
    import pandas as pd

    from omr_codegen.study import sample_parameters
    from omr_codegen.study import analyse

    drawn = ("[parameters.k_t]\ndistribution = \"uniform\"\nlow = 0.9\nhigh = 1.1\nrelative = true\n"
             "[parameters.wheel1_distance]\ndistribution = \"uniform\"\nlow = 0.18\nhigh = 0.2\n")
    untied = load_study(write_study(tmp_path / "untied", samples=16, extra=drawn))
    spec = load_study(write_study(tmp_path / "tied", samples=16, extra="[parameters.k_b]\nsame_as = \"k_t\"\n"
                                  + drawn + "[parameters.wheel3_distance]\nsame_as = \"wheel1_distance\"\n"))
    assert [d.name for d in spec.distributions] == ["m", "c_roll", "tau_coulomb", "k_t", "wheel1_distance"]
    assert spec.recorded == [d.name for d in spec.distributions] + ["k_b", "wheel3_distance"]
    values = design(spec)
    assert np.array_equal(values[:, :5], design(untied))
    kt, kb = spec.robot.k_t, spec.robot.k_b
    u = unit_design(5, 16, "sobol", 7)[:, 3]
    factor = 0.9 + u * (1.1 - 0.9)
    assert np.array_equal(values[:, 3], factor * kt) and np.array_equal(values[:, 5], factor * kb)
    assert np.array_equal(values[:, 6], values[:, 4])
    for row in values:
        params = sample_parameters(spec, row)
        assert params["k_b"] == row[5] and params["k_t"] == row[3]
        assert math.hypot(params["wheel3_x"], params["wheel3_y"]) == pytest.approx(row[4], rel=1e-15)
    rows = [{"sample": i, "message": "", "saturation": 0.0, "run": run, "controller": run,
             "gain_set": "base" if run == "pofc" else "", "status": "ok",
             **{f"p.{n}": v for n, v in zip(spec.recorded, values[i])},
             **{c: float(i) for c in spec.index_columns()}, "MAE_xy@steady": float(values[i, 5])}
            for i in range(16) for run in ("pofc", "rac")]
    s = analyse(spec, pd.DataFrame(rows))
    assert set(s.sensitivity["rac"]) == {"m", "c_roll", "tau_coulomb", "k_t", "wheel1_distance"}
    assert s.sensitivity["rac"]["k_t"] == pytest.approx(1.0)


@pytest.mark.parametrize("name", ["paper_circle", "paper_lemniscate"])
def test_the_paper_studies_tie_k_b_to_k_t_and_draw_each_wheels_contact_radius(name):
    spec = load_study(name)
    assert [(t.name, t.target) for t in spec.ties] == [("k_b", "k_t")]
    wheels = [d for d in spec.distributions if d.name.endswith("_distance")]
    assert [d.name for d in wheels] == ["wheel1_distance", "wheel2_distance", "wheel3_distance"]
    assert all(d.support() == (0.182, 0.202) and d.base == pytest.approx(spec.robot.L_0) for d in wheels)


def _table(name: str, body: str) -> str:
    return f"[parameters.{name}]\n{body}\n"


UNIFORM = 'distribution = "uniform"\nlow = 0.18\nhigh = 0.2'
BAD_SAMPLED = [  # (tables, the key refused, what the line says)
    (_table("wheel2_distance", UNIFORM) + _table("wheel2_y", UNIFORM), "parameters.wheel2_distance",
     "no [parameters.wheel2_y] beside it"),
    (_table("wheel1_x", UNIFORM) + _table("wheel_distance", UNIFORM), "parameters.wheel_distance",
     "no [parameters.wheel1_x] beside it"),
    (_table("wheel4_distance", UNIFORM), "parameters.wheel4_distance", "a wheel of the robot, which has 3"),
    (_table("wheel_distance", UNIFORM) + _table("wheel3_distance", UNIFORM), "parameters.wheel3_distance",
     "beside [parameters.wheel_distance]"),
    (_table("wheel2_distance", 'distribution = "uniform"\nlow = 0.0\nhigh = 0.2'), "parameters.wheel2_distance.low",
     "keeps wheel2_distance > 0"),
    (_table("wheel2_distance", 'distribution = "normal"\nmean = 0.19\nstd = 0.01'),
     "parameters.wheel2_distance.low", "keeps wheel2_distance > 0"),
    (_table("wheel_distance", 'distribution = "uniform"\nlow = -0.5\nhigh = 1.05\nrelative = true'),
     "parameters.wheel_distance.low", "keeps wheel1_distance > 0"),
    (_table("wheel1_distance", 'distribution = "uniform"\nlow = 1e11\nhigh = 1e12'),
     "parameters.wheel1_distance.low", "keeps wheel1_distance > 0 and <= 1e+06"),
    (_table("wheel_distance", 'same_as = "m"'), "parameters.wheel_distance.same_as", "every wheel its own draw"),
    (_table("k_b", 'same_as = "k_q"'), "parameters.k_b.same_as", "a parameter this file draws"),
    (_table("k_b", 'same_as = "k_t"'), "parameters.k_b.same_as", "a parameter this file draws"),  # k_t not drawn
    (_table("k_b", 'same_as = "k_b"'), "parameters.k_b.same_as", "do not chain"),
    (_table("k_b", 'same_as = "I_v"') + _table("I_v", 'same_as = "k_b"'), "parameters.k_b.same_as", "do not chain"),
    (_table("k_b", 'same_as = "m"') + _table("R_a", 'same_as = "k_b"'), "parameters.R_a.same_as", "do not chain"),
    (_table("k_b", 'same_as = "m"\n' + UNIFORM), "parameters.k_b.distribution", "nothing beside same_as"),
    (_table("b_0", 'same_as = "tau_coulomb"'), "parameters.b_0.same_as", "keeps b_0 >= 1e-12 and <= 1e+12"),  # tau_coulomb reaches 0
]


@pytest.mark.parametrize("tables,key,why", BAD_SAMPLED, ids=[f"{k}-{w}" for _, k, w in BAD_SAMPLED])
def test_bad_wheel_distances_and_ties_say_why(tmp_path, tables, key, why):
    """Each refusal of a wheel distance or a tie names its key (the CLI's one line is
    checked with the others below) and says what is wrong."""
    from omr_codegen.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        load_study(write_study(tmp_path, extra=tables))
    assert info.value.field == key and why in info.value.expected, info.value.line()


BAD = [
    ("samples = 6", "samples = 0", "samples"),
    ("seed = 7", "seed = -1", "seed"),
    ('sampler = "sobol"', 'sampler = "random"', "sampler"),
    ('scenario = "short.toml"', 'scenario = "nowhere.toml"', "scenario"),
    ('controllers = ["pofc", "rac"]', 'controllers = ["pofc", "lqr"]', "controllers"),
    ('rac_velocity = "differenced"', 'rac_velocity = "measured"', "rac_velocity"),
    ("[parameters.m]", "[parameters.mass]", "parameters.mass"),
    ('distribution = "uniform"', 'distribution = "beta"', "parameters.m.distribution"),
    ("low = 0.7\nhigh = 1.3", "low = 1.3\nhigh = 0.7", "parameters.m.high"),
    ("low = 0.7\nhigh = 1.3", "low = -0.5\nhigh = 1.3", "parameters.m.low"),
    ("std = 0.002\nlow = 0.0\n", "std = 0.002\n", "parameters.tau_coulomb.low"),
    ("sigma = 0.5", "sigma = 0.5\nspread = 2", "parameters.c_roll.spread"),
    ('window = "steady"', 'window = "after"', "accuracy.window"),
    ('index = "MAE_xy"', 'index = "RMS_xy"', "accuracy.index"),
    ("seed = 7", "seed = 7\nsamlpes = 4", "samlpes"),
    (None, '[mismatch]\nfactors = { mass = 2.0 }', "mismatch.factors.mass"),
    (None, '[mismatch]\nfactors = { m = -2.0 }', "mismatch.factors.m"),
    (None, '[mismatch]\nrobot = "missing_robot.toml"', "mismatch.robot"),
    (None, '[pofc_gains.slow]\nomega_o = [8.0, 8.0]', "pofc_gains.slow.omega_o"),
    (None, '[pofc_gains.slow]\nLambda = [16.0, 16.0, -4.0]', "pofc_gains.slow.Lambda[2]"),
    (None, '[pofc_gains.slow]\ninput_gain = "tuned"', "pofc_gains.slow.input_gain"),
    (None, '[rac_gains.paper]\nK_p = [16.0, 16.0]', "rac_gains.paper.K_p"),
    (None, '[rac_gains.paper]\nK_i = [1.0, 1.0, 1.0]', "rac_gains.paper.K_i"),
    (None, '[rac_gains.2fast]\nK_p = [16.0, 16.0, 16.0]', "rac_gains.2fast"),
    (None, 'rac_gains = 3', "rac_gains"),
    *((None, tables, key) for tables, key, _ in BAD_SAMPLED),
]


@pytest.mark.parametrize("old,new,key", BAD, ids=[b[2] for b in BAD])
def test_bad_study_files_are_refused_by_key(tmp_path, cli, old, new, key):
    path = write_study(tmp_path)
    text = path.read_text()
    assert old is None or old in text
    path.write_text(text + new + "\n" if old is None else text.replace(old, new, 1))
    r = cli("study", str(path), "--out", str(tmp_path / "out"), "--workers", "0")
    assert r.code == 2, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omr-codegen: error: ") and f"{key} = " in lines[0], r.err
    assert not (tmp_path / "out").exists()


def test_pofc_gains_without_pofc_are_refused(tmp_path, cli):
    """A [pofc_gains] table in a study that runs no POFC would be ignored in silence."""
    path = write_study(tmp_path, extra="[pofc_gains.fast]\nomega_o = [20.0, 20.0, 20.0]\n")
    path.write_text(path.read_text().replace('controllers = ["pofc", "rac"]', 'controllers = ["rac"]', 1))
    r = cli("study", str(path), "--out", str(tmp_path / "out"), "--workers", "0")
    assert r.code == 2, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("omr-codegen: error: ") and "pofc_gains = " in lines[0], r.err
    assert "no [pofc_gains] table when controllers has no \"pofc\"" in lines[0], r.err
    assert not (tmp_path / "out").exists()


def test_bad_options_are_refused(tmp_path, cli):
    path = write_study(tmp_path)
    r = cli("study", str(path), "--workers", "2", "--scheduler", "tcp://127.0.0.1:1")
    assert r.code == 2 and "--workers" in r.err
    r = cli("study", str(path), "--workers", "many")
    assert r.code == 2 and "--workers" in r.err


# --------------------------------------------------------------------------- #
# One sample
# --------------------------------------------------------------------------- #


def test_a_sample_runs_the_plant_with_its_own_parameters(tmp_path, fmus):
    """run_sample's rows are the indices of a fresh closed loop with the sample's
    parameters (the mismatch reaches the plant; nothing is compiled per sample)."""
    import hashlib

    from omr_codegen.cosim import closed_loop
    from omr_codegen.metrics import run_indices
    from omr_codegen.study import Job, sample_parameters

    spec = load_study(write_study(tmp_path))
    paths, _ = fmus
    blobs = {hashlib.sha256(p.read_bytes()).hexdigest(): p.read_bytes() for p in paths.values()}
    sha = {r: hashlib.sha256(p.read_bytes()).hexdigest() for r, p in paths.items()}
    job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
              spec.rac_velocity, sha["plant"], (("rac", "rac", "", sha["rac"]), ("pofc", "pofc", "base",
                                                                                  sha["pofc:base"])))
    values = design(spec)
    for i in (0, 3):
        params = sample_parameters(spec, values[i])
        rows = run_sample(job, i, params, blobs)
        for row, (ctl, role) in zip(rows, (("rac", "rac"), ("pofc", "pofc:base"))):
            run = closed_loop(paths["plant"], paths[role], ctl, spec.scenario.reference, spec.scenario.duration,
                              params, rac_velocity="differenced")
            steady = run_indices(run.data, spec.windows)[1]
            assert row["MAE_xy@steady"] == steady.MAE_xy and row["IAE_theta@steady"] == steady.IAE_theta
            assert row["status"] == "ok"
    assert run_sample(job, 0, sample_parameters(spec, values[0]), blobs)[0]["MAE_xy@steady"] != \
        run_sample(job, 3, sample_parameters(spec, values[3]), blobs)[0]["MAE_xy@steady"]


# --------------------------------------------------------------------------- #
# Execution
# --------------------------------------------------------------------------- #


@pytest.mark.slow
def test_results_are_identical_in_process_and_on_local_clusters_of_1_and_2_workers(tmp_path, fmus):
    spec = load_study(write_study(tmp_path, samples=6))
    outs = {}
    for workers in (0, 1, 2):
        out = tmp_path / f"w{workers}"
        result = run_study(spec, out, workers=workers, fmus=fmus, batch=2, flush_seconds=math.inf,  # parts by count
                           progress=open(os.devnull, "w"))
        assert result.ran == 6
        outs[workers] = out
    base = rows_of(outs[0])
    assert len(base) == 12 and [(r["sample"], r["run"]) for r in base] == \
        [(i, run) for i in range(6) for run in ("pofc", "rac")]
    assert len({r["MAE_xy@steady"] for r in base}) == 12  # every run its own
    for w in (1, 2):
        assert same(rows_of(outs[w]), base)
        assert (outs[w] / "results.parquet").read_bytes() == (outs[0] / "results.parquet").read_bytes()
        assert (outs[w] / "summary.md").read_text() == (outs[0] / "summary.md").read_text()
    parts = sorted((outs[2] / PARTS).iterdir())
    assert len(parts) == 3  # batches of 2 samples, each a complete Parquet file
    streamed = [r for p in parts for r in pq.read_table(p).to_pylist()]
    assert same(sorted(streamed, key=lambda r: (r["sample"], r["run"])), base)


@pytest.mark.slow
def test_wheel_distances_and_ties_are_recorded_and_the_same_on_a_local_cluster(tmp_path, fmus):
    """A study drawing every wheel's distance and tying k_b to k_t records p.NAME for
    each (the tie too), gives the same bytes in-process and on 2 workers, and its
    summary says what the tie and the distances mean."""
    spec = load_study(write_study(tmp_path, samples=4, extra=_table("wheel_distance", UNIFORM)
                                  + _table("k_t", 'distribution = "uniform"\nlow = 0.9\nhigh = 1.1\nrelative = true')
                                  + _table("k_b", 'same_as = "k_t"')))
    outs = [tmp_path / f"w{w}" for w in (0, 2)]
    for workers, out in zip((0, 2), outs):
        run_study(spec, out, workers=workers, fmus=fmus, progress=open(os.devnull, "w"))
    assert (outs[0] / "results.parquet").read_bytes() == (outs[1] / "results.parquet").read_bytes()
    rows = rows_of(outs[0])
    assert len(rows) == 8 and all(r["status"] == "ok" for r in rows)
    values = design(spec)
    for r in rows:
        recorded = [r[f"p.{n}"] for n in ("wheel1_distance", "wheel2_distance", "wheel3_distance", "k_t", "k_b")]
        assert recorded == list(values[r["sample"], 3:])
        assert r["p.k_b"] / spec.robot.k_b == pytest.approx(r["p.k_t"] / spec.robot.k_t, rel=1e-15)
    summary = (outs[0] / "summary.md").read_text()
    assert f"| k_b | k_t's draw (the same factor on {spec.robot.k_b:g}) |" in summary
    assert "along the ray from the centre" in summary


@pytest.mark.slow
def test_a_real_scheduler_and_two_worker_processes_even_when_one_is_killed(tmp_path, fmus):
    """``dask scheduler`` and two ``dask worker`` processes (no nanny, so a killed worker
    stays dead); one is killed with SIGKILL once samples are finishing. Every sample
    is there once, identical to the in-process run."""
    spec = load_study(write_study(tmp_path, samples=40, duration=10.0))
    reference = tmp_path / "ref"
    run_study(spec, reference, workers=0, fmus=fmus, progress=open(os.devnull, "w"))
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    started = [procs.popen([str(BIN / "dask"), "scheduler", "--scheduler-file", str(sched_file), "--port", "0",
                            "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)]
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        import json

        time.sleep(0.2)
        address = json.loads(sched_file.read_text())["address"]
        for _ in range(2):
            started.append(procs.popen([str(BIN / "dask"), "worker", address, "--nthreads", "1", "--no-nanny",
                                        "--no-dashboard"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                       env=env))
        from distributed import Client

        with Client(address, timeout="30s") as c:
            c.wait_for_workers(2, timeout=60)
        out = tmp_path / "cluster"
        killed: dict[str, int] = {}

        def killer() -> None:
            while time.monotonic() < deadline + 120:
                done = len(list((out / PARTS).glob("*.parquet"))) if (out / PARTS).is_dir() else 0
                if done >= 1:
                    killed["parts_at_kill"] = done
                    started[1].send_signal(signal.SIGKILL)
                    return
                time.sleep(0.005)

        thread = threading.Thread(target=killer)
        thread.start()
        result = run_study(spec, out, scheduler=address, fmus=fmus, batch=1, flush_seconds=0.0,
                           progress=open(os.devnull, "w"))
        thread.join()
        assert started[1].wait(5) == -signal.SIGKILL and killed["parts_at_kill"] < spec.samples
        assert result.ran == 40
        rows = rows_of(out)
        assert [(r["sample"], r["run"]) for r in rows] == [(i, run) for i in range(40) for run in ("pofc", "rac")]
        assert same(rows, rows_of(reference))
    finally:
        procs.stop(started)


@pytest.mark.slow
def test_interrupted_study_is_refused_without_resume_and_completed_with_it(tmp_path, fmus):
    """A Ctrl-C (SIGINT to the process group, as a terminal sends it: the study and its
    two local workers) ends `omr-codegen study` with exit 130 and one line, no worker's
    traceback, and keeps the finished samples; a rerun without --resume refuses, with
    --resume runs only the rest; the results equal an uninterrupted run's, nothing
    lost, nothing twice."""
    spec_path = write_study(tmp_path, samples=48, duration=30.0)  # long enough to interrupt on the native master
    out = tmp_path / "out"
    proc = procs.popen([str(BIN / "omr-codegen"), "study", str(spec_path), "--out", str(out), "--workers", "2"],
                       stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                       preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / PARTS).is_dir() and list((out / PARTS).glob("*.parquet")):
            break
        time.sleep(0.01)
    workers = [c for c in psutil.Process(proc.pid).children(recursive=True) if "spawn_main" in " ".join(c.cmdline())]
    ignored = [int(next(line.split()[1] for line in Path(f"/proc/{w.pid}/status").read_text().splitlines()
                        if line.startswith("SigIgn:")), 16) >> (signal.SIGINT - 1) & 1 for w in workers]
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert len(workers) == 2 and ignored == [1, 1], (workers, ignored)  # only the study acts on a Ctrl-C
    assert proc.returncode == 130, err
    lines = [line for line in err.replace("\r", "\n").splitlines() if line and not line.startswith("study:")]
    assert len(lines) == 1 and "interrupted" in lines[0], err
    kept = [r for p in (out / PARTS).glob("*.parquet") for r in pq.read_table(p).to_pylist()]
    assert 0 < len(kept) < 96 and not (out / "results.parquet").exists()
    again = subprocess.run([str(BIN / "omr-codegen"), "study", str(spec_path), "--out", str(out), "--workers", "0"],
                           capture_output=True, text=True)
    assert again.returncode == 2 and "--resume" in again.stderr
    resumed = run_study(load_study(spec_path), out, workers=0, resume=True, fmus=fmus, progress=open(os.devnull, "w"))
    assert resumed.resumed == len({r["sample"] for r in kept}) and resumed.ran == 48 - resumed.resumed
    full = tmp_path / "full"
    run_study(load_study(spec_path), full, workers=0, fmus=fmus, progress=open(os.devnull, "w"))
    rows = rows_of(out)
    assert [(r["sample"], r["run"]) for r in rows] == [(i, run) for i in range(48) for run in ("pofc", "rac")]
    assert same(rows, rows_of(full))
    streamed = [(r["sample"], r["run"]) for p in (out / PARTS).glob("*.parquet") for r in pq.read_table(p).to_pylist()]
    assert sorted(streamed) == sorted(set(streamed)) and len(streamed) == 96  # no part holds a run twice


@pytest.mark.slow
def test_the_cli_runs_a_study_on_a_local_cluster_and_owns_what_it_wrote(tmp_path, cli):
    import json

    path = write_study(tmp_path, samples=4)
    out = tmp_path / "out"
    (out).mkdir()
    (out / "summary.md").write_text("my notes\n")
    r = cli("study", str(path), "--out", str(out), "--workers", "0")
    assert r.code == 2 and "summary.md" in r.err and "--force" in r.err
    assert not list((out / PARTS).glob("*.parquet")) if (out / PARTS).exists() else True
    (out / "summary.md").unlink()
    r = cli("study", str(path), "--out", str(out), "--workers", "2")
    assert r.code == 0, r.err
    assert "pofc beats RAC in" in r.out
    manifest = json.loads((out / ".omr-manifest.json").read_text())
    on_disk = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != ".omr-manifest.json"}
    assert set(manifest["files"]) == on_disk and all(e["stage"] == "study" for e in manifest["files"].values())
    assert manifest["stages"]["study"]["complete"] is True
    summary = (out / "summary.md").read_text()
    assert manifest["stages"]["study"]["file_sha256"] in summary
    r = cli("study", str(path), "--out", str(out), "--workers", "0", "--resume")
    assert r.code == 0 and "0 run now, 4 kept" in r.out
    path.write_text(path.read_text().replace("seed = 7", "seed = 8"))
    r = cli("study", str(path), "--out", str(out), "--workers", "0")
    assert r.code == 2 and "another study" in r.err


# --------------------------------------------------------------------------- #
# The analysis
# --------------------------------------------------------------------------- #


def test_analysis_counts_failures_as_worst_and_pairs_per_sample(tmp_path):
    """Statistics on a hand-made table: failures are never dropped, quantiles are
    sample values, the paired fraction is per sample, the rank correlation has the
    sign of the dependence built in."""
    import pandas as pd

    from omr_codegen.study import analyse

    spec = load_study(write_study(tmp_path, samples=10))
    rng = np.random.default_rng(3)
    m = np.linspace(25, 45, 10)
    rows = []
    for i in range(10):
        base = {"sample": i, "message": "", "saturation": 0.0, "p.m": m[i], "p.c_roll": rng.uniform(0.005, 0.1),
                "p.tau_coulomb": rng.uniform(0, 0.008)}
        cols = {c: 1.0 for c in spec.index_columns()}
        rac = 0.001 * (1 + i)                                   # grows with m
        pofc = 0.0055 if i % 2 else 0.0005
        rows.append({**base, **cols, "run": "rac", "controller": "rac", "gain_set": "",
                     "status": "ok", "MAE_xy@steady": rac})
        rows.append({**base, **cols, "run": "pofc", "controller": "pofc", "gain_set": "base",
                     "status": "fmu_error" if i in (8, 9) else "ok", "MAE_xy@steady": pofc if i < 8 else math.nan})
    s = analyse(spec, pd.DataFrame(rows))
    pofc, rac = (r for r in s.runs if r.label == "pofc"), (r for r in s.runs if r.label == "rac")
    pofc, rac = next(pofc), next(rac)
    assert pofc.failures == {"fmu_error": 2} and pofc.samples == 10
    assert pofc.p95 == math.inf and pofc.worst == math.inf and pofc.worst_sample == 8
    assert pofc.median == 0.0055  # 4 x 0.0005, 4 x 0.0055, 2 failed: the 5th smallest
    assert pofc.meeting == pytest.approx(0.4)                   # below 0.004: samples 0, 2, 4, 6
    assert rac.median == 0.005 and rac.worst == 0.010 and rac.worst_parameters["m"] == 45
    assert rac.meeting == pytest.approx(0.3)
    wins = [(0.0005 if i % 2 == 0 else 0.0055) < 0.001 * (1 + i) for i in range(8)]
    assert s.paired["pofc"] == pytest.approx(sum(wins) / 10)
    assert s.sensitivity["rac"]["m"] == pytest.approx(1.0)


def _hand_rows(spec, values, index, status=lambda i, run: "ok", saturation=lambda i, run: 0.0) -> list[dict]:
    """Result rows of ``spec`` for the design ``values``: every index 1.0 but the
    headline, ``index(i, run)``; a row whose status is not ok has NaN indices."""
    rows = []
    for i in range(len(values)):
        for run, controller, gain_set in spec.runs:
            ok = status(i, run) == "ok"
            rows.append({"sample": i, "run": run, "controller": controller, "gain_set": gain_set,
                         "status": status(i, run), "message": "", "saturation": saturation(i, run),
                         **{f"p.{n}": v for n, v in zip(spec.recorded, values[i])},
                         **{c: 1.0 if ok else math.nan for c in spec.index_columns()},
                         spec.accuracy.column: index(i, run) if ok else math.nan})
    return rows


def test_saturated_runs_are_counted_and_flagged_with_how_long(tmp_path):
    """Issue 17, item 5: results.parquet records each run's saturation (the fraction of
    its samples with a motor clipped at u_max); the summary says how many runs
    saturate and for how long (median, 95th percentile, longest with its sample, as a
    share of the run and in seconds), flags the worst run's, and the console line
    counts them. An FMU error (no saturation recorded) is not counted."""
    import pandas as pd

    from omr_codegen.study import Summary, analyse, console_lines, markdown

    spec = load_study(write_study(tmp_path, samples=10))
    clipped = {2: 0.1, 5: 0.4, 7: 0.25}
    rows = _hand_rows(spec, design(spec), lambda i, run: 0.009 if (run, i) == ("pofc", 5) else 0.001,
                      status=lambda i, run: "fmu_error" if (run, i) == ("pofc", 9) else "ok",
                      saturation=lambda i, run: (math.nan if (run, i) == ("pofc", 9) else
                                                 clipped.get(i, 0.0) if run == "pofc" else 0.0))
    s = analyse(spec, pd.DataFrame(rows))
    pofc, rac = s.runs
    assert (pofc.saturated, pofc.saturation, pofc.saturation_sample) == (3, (0.25, 0.4, 0.4), 5)
    assert (rac.saturated, rac.saturation, rac.saturation_sample) == (0, (0.0, 0.0, 0.0), -1)
    assert pofc.worst_sample == 9 and math.isnan(pofc.worst_saturation)  # the failure is the worst
    page = markdown(spec, s, [], "0" * 64, {})
    section = page[page.index("## Saturation"):]
    assert f"u_max = {spec.controller.u_max:g} V" in section and "(2 s)" in section
    assert "| pofc | 3 of 10 (30.0 %) | 25.0 % / 40.0 % / 40.0 % = 0.8 s (#5) |" in section
    assert "| rac | 0 of 10 | - |" in section
    assert [line for line in console_lines(s) if line.strip().startswith("pofc")][0].endswith("1 failed; 3 saturate")
    rows = [r for r in rows if not (r["run"] == "pofc" and r["sample"] == 9)] + \
        [{**r, "status": "ok", "saturation": 0.3, spec.accuracy.column: 0.05} for r in rows
         if r["run"] == "pofc" and r["sample"] == 9]
    s = analyse(spec, pd.DataFrame(rows))
    assert s.runs[0].worst_saturation == 0.3 and s.runs[0].saturated == 4
    assert "- worst pofc (sample 9, ok, at u_max 30.0 % of the run): " in markdown(spec, s, [], "0" * 64, {})
    record = json.dumps(s.as_dict(), sort_keys=True)  # NaN-safe: rac's constant index has NaN rho
    assert json.dumps(Summary.from_dict(json.loads(record)).as_dict(), sort_keys=True) == record


def test_a_study_records_the_saturation_the_run_had(tmp_path, fmus):
    """The saturation a study records is the fraction of the run's samples at which a
    motor's command is at +-u_max, recomputed here from the co-simulation itself (an
    exact comparison: the controller clips to u_max); a robot twenty times heavier
    saturates for longer than the nominal one, whose start on this short path
    already clips."""
    import hashlib

    from omr_codegen.cosim import closed_loop
    from omr_codegen.fmu.spec import is_motor
    from omr_codegen.study import Job, sample_parameters

    spec = load_study(write_study(tmp_path))
    paths, _ = fmus
    blobs = {hashlib.sha256(p.read_bytes()).hexdigest(): p.read_bytes() for p in paths.values()}
    sha = {r: hashlib.sha256(p.read_bytes()).hexdigest() for r, p in paths.items()}
    job = Job(spec.scenario.reference, spec.scenario.duration, tuple(spec.windows), spec.controller.u_max,
              spec.rac_velocity, sha["plant"], (("pofc", "pofc", "base", sha["pofc:base"]),))
    base = sample_parameters(spec, design(spec)[0])
    heavy = {**base, "m": 20 * base["m"], "I_v": 20 * base["I_v"]}
    got = {}
    for name, params in (("nominal", base), ("heavy", heavy)):
        (row,) = run_sample(job, 0, params, blobs)
        run = closed_loop(paths["plant"], paths["pofc:base"], "pofc", spec.scenario.reference,
                          spec.scenario.duration, params, rac_velocity="differenced")
        u = np.stack([run.data[n] for n in run.data.dtype.names if is_motor(n)])
        at_limit = np.any(np.abs(u) == spec.controller.u_max, axis=0)
        assert row["saturation"] == np.count_nonzero(at_limit) / at_limit.size, name
        got[name] = row["saturation"]
    assert 0.0 < got["nominal"] < got["heavy"] <= 1.0, got


def test_the_sensitivity_sees_a_v_shaped_effect_that_spearman_misses(tmp_path):
    """Issue 17, item 5: an index that grows with a parameter's distance from its
    nominal value either way (V-shaped, here |m - 35|: m drawn 0.7-1.3 x the nominal
    35 kg) has Spearman ~0 with the value, so a summary that led with Spearman said
    nothing drives it. The distance's Spearman is ~1, PAWN ranks m first (with two
    failed runs among them: PAWN is computed on ranks, failures worst), and the summary
    leads with PAWN. Where every run finished, PAWN is SALib's on the values
    (rank-invariant); a monotone effect (RAC's index = m) keeps Spearman ~1."""
    import pandas as pd
    from SALib.analyze import pawn as salib_pawn

    from omr_codegen.study import analyse, markdown

    spec = load_study(write_study(tmp_path, samples=64))
    values = design(spec)
    m = values[:, 0]
    far = set(np.argsort(-np.abs(m - 35.0))[:2].tolist())  # the two farthest fail
    rows = _hand_rows(spec, values, lambda i, run: abs(m[i] - 35.0) if run == "pofc" else m[i],
                      status=lambda i, run: "fmu_error" if run == "pofc" and i in far else "ok")
    s = analyse(spec, pd.DataFrame(rows))
    assert s.nominal == {"m": 35.0, "c_roll": 0.02, "tau_coulomb": 0.003}
    assert abs(s.sensitivity["pofc"]["m"]) < 0.15 and s.sensitivity_abs["pofc"]["m"] > 0.95
    assert max(s.pawn["pofc"], key=s.pawn["pofc"].get) == "m" and s.pawn["pofc"]["m"] > 0.4
    floor = s.pawn_floor["pofc"]  # what a parameter of no influence gets at 64 samples
    assert s.pawn["pofc"]["m"] > floor + 0.2
    assert all(abs(s.pawn["pofc"][n] - floor) < 0.15 for n in ("c_roll", "tau_coulomb"))  # no influence
    assert s.sensitivity["rac"]["m"] == pytest.approx(1.0) and max(s.pawn["rac"], key=s.pawn["rac"].get) == "m"
    names = [d.name for d in spec.distributions]
    problem = {"num_vars": 3, "names": names, "bounds": [[float(values[:, j].min()), float(values[:, j].max())]
                                                         for j in range(3)]}
    direct = salib_pawn.analyze(problem, values, m, S=10, seed=spec.seed)["median"]
    assert [s.pawn["rac"][n] for n in names] == [float(v) for v in direct]
    page = markdown(spec, s, [], "0" * 64, {})
    section = page[page.index("## Which parameters drive it"):]
    assert section.index("PAWN leads") < section.index("Spearman")
    assert f"- pofc (PAWN of no influence: {floor:.2f}): m (PAWN {s.pawn['pofc']['m']:.2f}; " \
           f"rho {s.sensitivity['pofc']['m']:+.2f} / " \
           f"{s.sensitivity_abs['pofc']['m']:+.2f})" in section
    assert "| x_0 (nominal) | 35 | 0.02 | 0.003 |" in section


def test_analysis_reports_the_measured_pose_index_beside_the_true_one(tmp_path):
    """With sensing the results carry INDEX_meas@WINDOW: the summary gives its medians,
    how often it meets the accuracy and the paired fraction, from that column (here the
    true-pose index says RAC wins every sample, the measured one that POFC does)."""
    import pandas as pd

    from omr_codegen.study import analyse, markdown

    spec = load_study(write_study(tmp_path, samples=4))
    rows = []
    for i in range(4):
        base = {"sample": i, "message": "", "saturation": 0.0, "p.m": 30.0 + i, "p.c_roll": 0.02,
                "p.tau_coulomb": 0.003, **{c: 1.0 for c in spec.index_columns()}}
        rows.append({**base, "run": "rac", "controller": "rac", "gain_set": "", "status": "ok",
                     "MAE_xy@steady": 0.001, "MAE_xy_meas@steady": 0.02 + 0.01 * i})
        rows.append({**base, "run": "pofc", "controller": "pofc", "gain_set": "base", "status": "ok",
                     "MAE_xy@steady": 0.002, "MAE_xy_meas@steady": 0.001 if i < 3 else 0.05})
    s = analyse(spec, pd.DataFrame(rows))
    assert s.paired["pofc"] == 0.0 and s.measured_paired["pofc"] == pytest.approx(0.75)
    assert s.measured_column == "MAE_xy_meas@steady"
    assert s.measured["pofc"][2] == pytest.approx(0.75) and s.measured["rac"][2] == 0.0
    page = markdown(spec, s, [], "0" * 64, {})
    assert "pofc beats RAC on MAE_xy_meas@steady in 75.0 % of the samples" in page


@pytest.mark.parametrize("pending, threads", [(list(range(1024)), 2), (list(range(48)), 2), ([3, 5, 9], 16),
                                              ([7, 1, 4, 2] * 1 + list(range(10, 90)), 1), ([], 2)])
def test_chunks_cover_every_pending_sample_once_in_order(pending, threads):
    """A Dask task runs a chunk of samples: every pending sample is in exactly one, in
    order, none larger than MAX_CHUNK, and enough of them to keep every thread busy."""
    from omr_codegen.study import MAX_CHUNK, chunks

    got = chunks(pending, threads)
    assert [i for c in got for i in c] == pending
    assert all(0 < len(c) <= MAX_CHUNK for c in got)
    if len(pending) >= 8 * threads:
        assert len(got) >= 8 * threads
    else:
        assert all(len(c) == 1 for c in got)


def test_a_local_clusters_workers_run_with_the_studys_dask_configuration():
    """The local cluster's Dask settings (CLUSTER_CONFIG: every chunk handed out at once,
    no stack profiling, the housekeeping intervals) reach the worker processes, not only
    this one's scheduler: the workers are spawned, and get their configuration from the
    nanny at start-up."""
    import dask
    from distributed import Client

    from omr_codegen.study.executor import CLUSTER_CONFIG, local_cluster

    def worker_config(keys):
        import dask

        return {k: dask.config.get(k) for k in keys}

    assert dask.config.get("distributed.admin.tick.interval") != CLUSTER_CONFIG["distributed.admin.tick.interval"]
    with local_cluster(1) as cluster, Client(cluster) as client:
        got = list(client.run(worker_config, list(CLUSTER_CONFIG)).values())
    assert got == [CLUSTER_CONFIG]


def test_a_normal_or_lognormal_without_bounds_is_untruncated_and_has_a_digest(tmp_path):
    """low and high are optional for the normal and the log-normal (untruncated there):
    such a study loads, draws, and has a digest (its infinite bounds are JSON too)."""
    import json

    from omr_codegen.study import study_digest

    extra = """
[parameters.theta0]
distribution = "normal"
mean = 0.0
std = 0.1
[parameters.payload_mass]  # the FMU takes any value >= 0: an untruncated log-normal stays in range
distribution = "lognormal"
median = 0.001
sigma = 0.2
"""
    spec = load_study(write_study(tmp_path, samples=64, extra=extra))
    by_name = {d.name: d for d in spec.distributions}
    assert by_name["theta0"].low == -math.inf and by_name["theta0"].high == math.inf
    values = design(spec)
    theta0 = values[:, spec.recorded.index("theta0")]
    assert np.all(np.isfinite(theta0)) and theta0.min() < -0.15 and theta0.max() > 0.15  # beyond 1.5 sigma
    digest = study_digest(spec, {"plant": "x"})
    assert len(digest) == 64
    json.dumps(spec.resolved(), allow_nan=False)
    assert study_digest(spec, {"plant": "x"}) != study_digest(load_study(write_study(tmp_path / "b", samples=64)),
                                                             {"plant": "x"})


def test_a_drawn_whole_number_is_recorded_as_the_integer_the_run_uses(tmp_path):
    """Encoder counts and delays are drawn as reals and rounded: the recorded sample
    value is that integer, the one the sensing of the run gets."""
    extra = """
[sensing]
seed = 0
[sensing.encoders]
counts = 1024
[parameters."sensing.encoders.counts"]
distribution = "uniform"
low = 500.0
high = 2000.0
[parameters."sensing.encoders.delay"]
distribution = "uniform"
low = 0.0
high = 3.0
"""
    spec = load_study(write_study(tmp_path, samples=16, extra=extra))
    values = design(spec)
    for name in ("sensing.encoders.counts", "sensing.encoders.delay"):
        col = values[:, spec.recorded.index(name)]
        assert np.array_equal(col, np.round(col)) and len(set(col)) > 2
    for row in values:
        params = dict(zip(spec.recorded, row))
        sensing = spec.scenario.sensing.with_values({k: v for k, v in params.items() if k.startswith("sensing.")})
        assert sensing.encoders.counts == params["sensing.encoders.counts"]
        assert sensing.encoders.delay == params["sensing.encoders.delay"]


# --------------------------------------------------------------------------- #
# Refusals: what they say, and what they leave behind
# --------------------------------------------------------------------------- #


def _quiet():
    return open(os.devnull, "w")


def _refusal(call) -> str:
    """The one line of the ConfigError ``call()`` raises."""
    from omr_codegen.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        call()
    return info.value.line()


def _on_disk(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_damaged_or_unowned_parts_of_this_study_are_discarded_with_resume_and_force(tmp_path, fmus):
    """A truncated part of this very study and a copy nobody claimed: every refusal
    points to what helps (--resume --force), changes nothing, and --resume --force
    deletes just those two and reruns their samples; the results equal a clean run's."""
    import json
    import shutil

    spec = load_study(write_study(tmp_path, samples=4))
    clean, out = tmp_path / "clean", tmp_path / "out"
    run_study(spec, clean, workers=0, fmus=fmus, batch=2, flush_seconds=math.inf, progress=_quiet())
    run_study(spec, out, workers=0, fmus=fmus, batch=2, flush_seconds=math.inf, progress=_quiet())
    first, second = sorted((out / PARTS).iterdir())
    first.write_bytes(first.read_bytes()[:100])                              # damaged
    unowned = out / PARTS / (second.name[:17] + "000099.parquet")
    shutil.copyfile(second, unowned)                                         # not in the manifest
    before = _on_disk(out)
    for resume, force in ((True, False), (False, False), (False, True)):
        line = _refusal(lambda: run_study(spec, out, workers=0, fmus=fmus, resume=resume, force=force,
                                          progress=_quiet()))
        assert "--resume --force" in line and "pass --resume to complete it" not in line, line
        assert _on_disk(out) == before
    result = run_study(spec, out, workers=0, fmus=fmus, resume=True, force=True, batch=2, flush_seconds=math.inf,
                       progress=_quiet())
    assert result.resumed == 2 and result.ran == 2
    assert not first.exists() and not unowned.exists()
    assert same(rows_of(out), rows_of(clean))
    manifest = json.loads((out / ".omr-manifest.json").read_text())
    on_disk = {str(p.relative_to(out)) for p in out.rglob("*") if p.is_file() and p.name != ".omr-manifest.json"}
    assert set(manifest["files"]) == on_disk
    streamed = sorted((r["sample"], r["run"]) for p in (out / PARTS).iterdir() for r in pq.read_table(p).to_pylist())
    assert streamed == [(i, run) for i in range(4) for run in ("pofc", "rac")]  # nothing twice


def test_a_refused_or_interrupted_study_leaves_no_directory_it_made_empty(tmp_path, fmus, monkeypatch):
    """A bad --scheduler, a foreign summary.md and a Ctrl-C before the first sample
    finishes: the directories run_study made (OUT's missing parents, OUT, parts/) are
    gone again; a directory that was there before stays, with what was in it."""
    import omr_codegen.study.executor as executor

    spec = load_study(write_study(tmp_path, samples=4))
    new = tmp_path / "new" / "out"
    line = _refusal(lambda: run_study(spec, new, scheduler="not a url", fmus=fmus, progress=_quiet()))
    assert line.startswith("--scheduler = 'not a url'") and not (tmp_path / "new").exists(), line
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "summary.md").write_text("my notes\n")
    line = _refusal(lambda: run_study(spec, mine, workers=0, fmus=fmus, progress=_quiet()))
    assert "summary.md" in line and _on_disk(mine) == {"summary.md": b"my notes\n"}
    assert sorted(p.name for p in mine.iterdir()) == ["summary.md"]

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(executor, "run_sample", interrupted)  # what the executor calls in this process
    (mine / "summary.md").unlink()
    for out in (new, mine):
        with pytest.raises(KeyboardInterrupt):
            run_study(spec, out, workers=0, fmus=fmus, progress=_quiet())
    assert not (tmp_path / "new").exists() and mine.is_dir() and not list(mine.iterdir())


@pytest.mark.parametrize("where, said", [
    ("/proc/omr-study-test", "/proc/omr-study-test"),
    ("a_file/sub", "a_file is a file"),
    ("up/parts", "up/parts"),  # a file of the user's named parts, in --out
])
def test_an_out_directory_that_cannot_be_made_is_refused_in_one_line(tmp_path, fmus, where, said):
    """--out where no directory can be made, or with a user's file named ``parts`` in
    it: one line naming --out and what was expected; nothing made, the file kept."""
    spec = load_study(write_study(tmp_path, samples=4))
    (tmp_path / "a_file").write_text("mine\n")
    (tmp_path / "up").mkdir()
    (tmp_path / "up" / "parts").write_text("mine too\n")
    before = _on_disk(tmp_path)
    target = where if where.startswith("/") else str(tmp_path / where.removesuffix("/parts"))
    line = _refusal(lambda: run_study(spec, target, workers=0, fmus=fmus, progress=_quiet()))
    assert line.startswith(("--out = ", f"--out = '{target}")) and ": expected a directory" in line, line
    assert said in line, line
    assert _on_disk(tmp_path) == before and not (tmp_path / "a_file").is_dir()
    assert sorted(p.name for p in (tmp_path / "up").iterdir()) == ["parts"]


SENSING = "[sensing.encoders]\ncounts = 1024\n"
BAD_LINES = [  # (argv after the study file, what the study file gets, what the one line must say, must not say)
    (["--workers", "-1"], "", "--workers = '-1': expected an integer from 0 ", "from 1 to"),
    ([], "[mismatch]\nrobot = 5\n", "study.toml: mismatch.robot = 5: expected a file name", "= 5: study.toml"),
    ([], "", "study.toml: robot = 5: expected a file name", "= 5: study.toml"),
    ([], SENSING + _table("sensing.seed", UNIFORM), "parameters.sensing.seed = {", "seed.distribution"),
    ([], SENSING + _table("sensing.encoders", UNIFORM), "parameters.sensing.encoders = {", "distribution ="),
    ([], SENSING + _table("sensing.encoders.counts", 'distribution = "uniform"\nlow = 0.0\nhigh = 2048.0'),
     "parameters.sensing.encoders.counts.low = 0.0: expected a bound that keeps sensing.encoders.counts >= 1",
     "plant FMU"),
]


@pytest.mark.parametrize("argv, extra, says, not_says", BAD_LINES, ids=[b[2][:40] for b in BAD_LINES])
def test_bad_study_options_and_keys_read_as_one_plain_line(tmp_path, cli, monkeypatch, argv, extra, says, not_says):
    """The line names the field once, its value, and what is expected (the real rule)."""
    path = write_study(tmp_path, extra=extra)
    if says.startswith("study.toml: robot"):
        path.write_text(path.read_text().replace("seed = 7", "seed = 7\nrobot = 5"))
    monkeypatch.chdir(tmp_path)
    r = cli("study", "study.toml", "--out", "out", "--workers", "0", *argv)
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1 and says in lines[0] and not_says not in lines[0], r.err
    assert not (tmp_path / "out").exists()


def test_an_empty_study_name_is_shown_as_given(tmp_path, cli):
    r = cli("study", "", "--out", str(tmp_path / "out"))
    assert r.code == 2 and "study = ''" in r.err and "'.'" not in r.err, r.err


def test_the_refusal_to_overwrite_says_what_force_does(tmp_path, fmus):
    spec = load_study(write_study(tmp_path, samples=4))
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "summary.md").write_text("my notes\n")
    line = _refusal(lambda: run_study(spec, tmp_path / "out", workers=0, fmus=fmus, progress=_quiet()))
    assert line.endswith("(pass --force to overwrite it anyway)"), line


def test_the_console_summary_says_failed_where_summary_md_does(tmp_path, cli, monkeypatch):
    """A quantile that lands on a failed run reads "failed" on the console, as in
    summary.md (the statistic is +inf inside), never "inf"."""
    import pandas as pd

    import omr_codegen.study as study
    from omr_codegen.study import analyse, markdown

    path = write_study(tmp_path, samples=4)
    spec = load_study(path)
    rows = []
    for i in range(4):
        base = {"sample": i, "message": "", "saturation": 0.0, "p.m": 30.0 + i, "p.c_roll": 0.02,
                "p.tau_coulomb": 0.003, **{c: 0.001 for c in spec.index_columns()}}
        rows.append({**base, "run": "rac", "controller": "rac", "gain_set": "", "status": "ok"})
        rows.append({**base, "run": "pofc", "controller": "pofc", "gain_set": "base",
                     "status": "fmu_error" if i >= 2 else "ok"})
    summary = analyse(spec, pd.DataFrame(rows))
    assert next(r for r in summary.runs if r.label == "pofc").p95 == math.inf
    monkeypatch.setattr(study, "run_study", lambda *a, **k: study.StudyResult(tmp_path, "0" * 64, [], 4, 0, 1.0,
                                                                                summary))
    r = cli("study", str(path), "--out", str(tmp_path / "out"), "--workers", "0")
    assert r.code == 0, r.err
    pofc = next(line for line in r.out.splitlines() if line.strip().startswith("pofc "))
    assert "p95 failed, worst failed" in pofc and "inf" not in r.out, r.out
    assert "| failed | failed (#" in markdown(spec, summary, [], "0" * 64, {})  # the same word


# --------------------------------------------------------------------------- #
# What a hostile new user found (issue 20, item 5): each case as it was reported
# --------------------------------------------------------------------------- #


def test_a_bare_name_is_the_shipped_study_whatever_the_directory_holds(tmp_path, cli, monkeypatch):
    """Item 15: `study quick --out quick` worked once, then the rerun with --resume
    refused ./quick (the output directory shadowed the shipped name). One rule: a
    bare name is the shipped study; a path with a separator, or a name ending in
    .toml, is a file. A bare name that is not shipped is refused, saying how to name
    the file of that name."""
    from omr_codegen.study import StudyResult, analyse, load_study, shipped_studies
    import omr_codegen.study as study
    import pandas as pd

    monkeypatch.chdir(tmp_path)
    ran = []
    spec_quick = load_study("quick")
    rows = [{"sample": 0, "run": run, "controller": run, "gain_set": "base" if run == "pofc" else "", "status": "ok",
             "message": "", "saturation": 0.0, **{f"p.{n}": 1.0 for n in spec_quick.recorded},
             **{c: 0.001 for c in spec_quick.index_columns()}} for run in ("pofc", "rac")]
    summary = analyse(spec_quick, pd.DataFrame(rows))
    monkeypatch.setattr(study, "run_study", lambda spec, out, **k: ran.append((spec, out)) or
                        StudyResult(Path(out), "0" * 64, [], 0, 1, 0.0, summary))
    (tmp_path / "quick").mkdir()  # what `study quick --out quick` left
    (tmp_path / "quick" / "summary.md").write_text("a finished study\n")
    r = cli("study", "quick", "--out", "quick", "--resume", "--workers", "0")
    assert r.code == 0, r.err
    assert Path(ran[-1][0].where) == Path(study.spec.__file__).parents[1] / "data" / "studies" / "quick.toml"
    mine = write_study(tmp_path / "mine")
    (tmp_path / "my_study").write_text(mine.read_text().replace('"short.toml"', '"mine/short.toml"'))
    r = cli("study", "my_study", "--out", "out", "--workers", "0")
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1 and "study = 'my_study': expected a shipped study (" in lines[0], r.err
    assert ", ".join(shipped_studies()) in lines[0] and "(./my_study for the file of that name)" in lines[0], r.err
    for name in ("./my_study", str(tmp_path / "my_study"), "mine/study.toml"):
        r = cli("study", name, "--out", "out", "--workers", "0")
        assert r.code == 0 and Path(ran[-1][0].where).resolve() in (tmp_path / "my_study", mine), (name, r.err)
    (tmp_path / "quick.toml").write_text(mine.read_text().replace('"short.toml"', '"mine/short.toml"'))
    r = cli("study", "quick.toml", "--out", "out", "--workers", "0")  # the file, not the shipped study
    assert r.code == 0 and Path(ran[-1][0].where) == Path("quick.toml") and ran[-1][0].samples == 6, r.err


def test_a_study_files_scenario_follows_the_same_rule(tmp_path):
    """Inside a study file, `scenario = "circle"` is the shipped circle even beside a
    ./circle of the user's; a bare name that is not shipped is refused by key; a name
    ending in .toml is a file relative to the study file."""
    from omr_codegen.errors import ConfigError

    path = write_study(tmp_path)
    (tmp_path / "circle").mkdir()
    (tmp_path / "short").write_text((tmp_path / "short.toml").read_text())
    path.write_text(path.read_text().replace('scenario = "short.toml"', 'scenario = "circle"'))
    assert load_study(path).scenario.name == "circle" and load_study(path).scenario.duration == 30.0
    path.write_text(path.read_text().replace('scenario = "circle"', 'scenario = "short"'))
    with pytest.raises(ConfigError) as info:
        load_study(path)
    assert info.value.field == "scenario" and "(./short for the file of that name)" in info.value.line()
    path.write_text(path.read_text().replace('scenario = "short"', 'scenario = "./short"'))
    assert load_study(path).scenario.duration == 2.0


@pytest.mark.slow  # a signal sent to a real two-worker study, then its resume (about a minute)
def test_kill_9_leaves_no_temporary_directory_that_a_later_run_does_not_remove(tmp_path):
    """Item 16: `kill -9` of a study left `omr-fmu-*` (each FMU instance's extraction)
    and `omr-study-fmus-*` (each worker's FMU files) in $TMPDIR, and no later run
    removed them. They now carry their process's PID and the tool's marker, as the
    verbs' scratch directories do: after the kill they are there (the case is real),
    and the next run (`--resume`, which completes the study) removes every one of
    them, leaving nothing of the tool's in $TMPDIR once it ends (Dask's own
    dask-scratch-space is Dask's to manage)."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = {**os.environ, "TMPDIR": str(tmp)}
    path = write_study(tmp_path, samples=48, duration=10.0)
    out = tmp_path / "out"
    proc = procs.popen([str(BIN / "omr-codegen"), "study", str(path), "--out", str(out), "--workers", "2"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / PARTS).is_dir() and list((out / PARTS).glob("*.parquet")):
                break
            time.sleep(0.05)
        tree = [proc.pid] + [c.pid for c in psutil.Process(proc.pid).children(recursive=True)]
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(30) == -signal.SIGKILL
        gone, alive = psutil.wait_procs([psutil.Process(p) for p in tree[1:] if psutil.pid_exists(p)], timeout=60)
        assert not alive, alive  # Dask ends a LocalCluster's workers when the study dies
    finally:
        procs.stop([proc])
    left = sorted(p.name for p in tmp.iterdir())
    assert any(n.startswith("omr-fmu-") for n in left) and any(n.startswith("omr-study-fmus-") for n in left), left
    again = subprocess.run([str(BIN / "omr-codegen"), "study", str(path), "--out", str(out), "--workers", "0",
                            "--resume"], capture_output=True, text=True, env=env, timeout=600)
    assert again.returncode == 0, again.stderr
    ours = sorted(p.name for p in tmp.iterdir() if p.name.startswith("omr-"))  # not Dask's dask-scratch-space
    assert ours == [], ours


def test_a_process_a_test_starts_dies_with_the_test_run(tmp_path):
    """Item 16: a test run killed mid-way left a `dask worker` alive for about an hour.
    Tests start their processes through procs.popen: here a stand-in for a test run
    (a Python process) starts `dask scheduler` through it and is killed with SIGKILL;
    the scheduler goes too (and is killed here if not, failing the test)."""
    argv = [sys.executable, "-c", "import sys, time; sys.path.insert(0, sys.argv[1]); import procs; "
            "p = procs.popen([sys.argv[2], 'scheduler', '--port', '0', '--no-dashboard'], stdout=-3, stderr=-3); "
            "print(p.pid, flush=True); time.sleep(600)", str(Path(__file__).parent), str(BIN / "dask")]
    runner = procs.popen(argv, stdout=subprocess.PIPE, text=True)
    child = None
    try:
        child = psutil.Process(int(runner.stdout.readline()))
        assert "scheduler" in " ".join(child.cmdline())
        runner.send_signal(signal.SIGKILL)
        runner.wait(30)
        try:
            child.wait(30)
        except psutil.TimeoutExpired:
            pytest.fail("the scheduler outlived the process that started it")
    finally:
        procs.stop([runner])
        if child is not None and child.is_running():
            child.kill()


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _listening(port: int, deadline: float) -> None:
    import socket

    while time.monotonic() < deadline:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.05)
    raise AssertionError(f"nothing listens on port {port}")


def test_a_listener_that_is_no_dask_scheduler_is_found_out_by_the_deadline():
    """The check behind `--scheduler`, in process, at a 1-s deadline: a listener that
    accepts and stays silent, and an HTTP server, are each found out by the deadline
    (the slow test below runs the verb on both, at the real timeout)."""
    import http.server
    import socket
    import threading

    from omr_codegen.study.executor import scheduler_problem

    silent = socket.socket()
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        for sock in (silent, server.socket):
            address = f"tcp://127.0.0.1:{sock.getsockname()[1]}"
            start = time.monotonic()
            problem = scheduler_problem(address, timeout=1.0)
            assert time.monotonic() - start < 30, address  # never waits on (the deadline is 1 s)
            assert problem is not None and problem.startswith("a Dask scheduler; the server there "), (address, problem)
    finally:
        server.shutdown()
        server.server_close()
        silent.close()


@pytest.mark.slow  # waits out the real 20-s timeout, twice side by side
def test_a_scheduler_that_is_no_dask_scheduler_is_refused_within_the_timeout(tmp_path):
    """Item 1: `--scheduler` on `python3 -m http.server` and on a listener that accepts
    and stays silent waited forever, despite the 20-s timeout. Both now exit 2 with one
    line saying the server there is not a Dask scheduler, before any FMU is built and
    with nothing written; the two run side by side, each bounded by the timeout (a
    run still waiting well after it fails the test, and is killed)."""
    import socket

    from omr_codegen.study.executor import SCHEDULER_TIMEOUT

    path = write_study(tmp_path, samples=4)
    silent = socket.socket()  # the kernel completes every connection; nobody ever reads or writes
    silent.bind(("127.0.0.1", 0))
    silent.listen(16)
    port = _free_port()
    http = procs.popen([sys.executable, "-m", "http.server", str(port), "--bind", "127.0.0.1"],
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    started: dict[str, subprocess.Popen] = {}
    try:
        _listening(port, time.monotonic() + 30)
        for name, where in (("http", port), ("silent", silent.getsockname()[1])):
            started[name] = procs.popen([str(BIN / "omr-codegen"), "study", str(path), "--out", str(tmp_path / name),
                                         "--scheduler", f"tcp://127.0.0.1:{where}"],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, proc in started.items():
            try:
                _, err = proc.communicate(timeout=SCHEDULER_TIMEOUT + 40)
            except subprocess.TimeoutExpired:
                pytest.fail(f"`study --scheduler` on the {name} listener still waits {SCHEDULER_TIMEOUT + 40:g} s on")
            lines = err.strip().splitlines()
            assert proc.returncode == 2 and len(lines) == 1, (name, err)
            assert lines[0].startswith("omr-codegen: error: --scheduler = 'tcp://127.0.0.1:"), (name, err)
            assert f"gave no Dask answer within {SCHEDULER_TIMEOUT:g} s, so it is not one" in lines[0], (name, err)
            assert not (tmp_path / name).exists()
    finally:
        procs.stop([*started.values(), http])
        silent.close()


@pytest.mark.parametrize("address, says", [
    ("tls://127.0.0.1:1", "tls:// needs Dask's TLS configuration"),
    ("ucx://127.0.0.1:1", "ucx:// needs Dask's UCX support"),
    ("http://127.0.0.1:1", "unknown address scheme 'http'"),
    ("inproc://somewhere", "inproc:// is within one process"),
    ("tcp://127.0.0.1:1", "nothing accepts connections at 127.0.0.1:1 (Connection refused)"),
])
def test_a_scheduler_address_dask_cannot_use_is_one_line(tmp_path, cli, address, says):
    """Item 3: `--scheduler tls://127.0.0.1:1` and `ucx://127.0.0.1:1` ended in a
    traceback with exit 1 (a TypeError inside Dask's comms). Now exit 2, one line
    naming --scheduler and what the scheme needs; nothing is built or written. A port
    where nothing listens is said at once, not after Dask's 20 s of retries."""
    path = write_study(tmp_path, samples=4)
    r = cli("study", str(path), "--out", str(tmp_path / "out"), "--scheduler", address)
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1, r.err
    assert lines[0].startswith(f"omr-codegen: error: --scheduler = '{address}': expected ") and says in lines[0], r.err
    assert not (tmp_path / "out").exists()


def test_more_local_workers_than_the_study_or_the_machine_can_use_are_refused(tmp_path, cli):
    """Item 5: `--workers 1024` was accepted for an 8-sample study on 2 cores; the run
    was OOM-killed with 57 workers orphaned. A local cluster of more workers than the
    study has chunks (here: 1 sample, so 1 chunk, against 2 workers) or than twice the
    machine's cores is refused in one line naming the limit, before any worker starts
    or anything is built."""
    from omr_codegen.study.executor import machine_cores

    cores = machine_cores()
    one = write_study(tmp_path / "one", samples=1)
    r = cli("study", str(one), "--out", str(tmp_path / "out"), "--workers", "2")
    lines = r.err.strip().splitlines()
    assert r.code == 2 and len(lines) == 1, r.err
    assert "--workers = 2: expected at most 1 local workers: no more than the study's 1 chunk of samples" in lines[0]
    assert "core" not in lines[0], r.err  # 2 workers are not more than twice the cores
    eight = write_study(tmp_path / "eight", samples=8)
    r = cli("study", str(eight), "--out", str(tmp_path / "out"), "--workers", "1024")
    lines = r.err.strip().splitlines()
    limit = min(2 * cores, 8)
    assert r.code == 2 and len(lines) == 1, r.err
    assert f"--workers = 1024: expected at most {limit} local workers: no more than twice this machine's {cores} " \
           f"core{'s' if cores > 1 else ''} ({2 * cores}) and no more than the study's 8 chunks" in lines[0], r.err
    assert not (tmp_path / "out").exists()
    r = cli("study", str(eight), "--out", str(tmp_path / "out"), "--workers", str(2 * cores + 1))
    assert r.code == 2 and f"twice this machine's {cores} core" in r.err, r.err
