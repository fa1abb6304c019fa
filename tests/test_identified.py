"""The identified robot's uncertainty (issue 21, item 6): the identified.json sidecar
`identify --out` writes, its refusals, and a study that draws its robots from it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from omr_codegen.errors import ConfigError
from omr_codegen.identified import SIDECAR, load_identified, sidecar_text
from omr_codegen.identify import Log, identify
from omr_codegen.spec import RobotSpec, load_robot
from omr_codegen.study import build_study_fmus, design, load_study, run_study
from omr_codegen.study.design import designed
from omr_codegen.study.summary import identified_lines

from test_identify import plant_log
from test_study import SHORT_SCENARIO

NAMES = RobotSpec.shared_names()

SCENARIO = SHORT_SCENARIO.format(duration=2.0, half=1.0)  # a 2-s circle, its second half the steady window

STUDY = """
samples = {samples}
seed = {seed}
scenario = "short.toml"
controllers = ["pofc"]
[accuracy]
index = "MAE_xy"
window = "steady"
below = 0.01
[uncertainty]
identified = "{sidecar}"
"""


@pytest.fixture(scope="module")
def fitted(default_fmus, model):
    """A fit of a 15-s log the plant FMU made of the nominal robot."""
    nominal = load_robot()
    t, u, phi = plant_log(default_fmus["omr_plant"], nominal, {}, seconds=15.0)
    return identify(Log(t=t, u=u, phi=phi, pose=None, sha256="0" * 64, where="memory"), nominal, model)


def write_sidecar(path: Path, fitted, covariance: np.ndarray | None = None, **changes) -> Path:
    doc = json.loads(sidecar_text(fitted))
    if covariance is not None:
        doc["covariance_physical"] = covariance.tolist()
    doc.update(changes)
    path.write_text(json.dumps(doc))
    return path


def study_file(directory: Path, sidecar: Path, samples: int = 8, seed: int = 5, extra: str = "") -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / "short.toml").write_text(SCENARIO)
    path = directory / "study.toml"
    path.write_text(STUDY.format(samples=samples, seed=seed, sidecar=sidecar) + extra)
    return path


def known_covariance(fitted) -> np.ndarray:
    """A correlated covariance over the parameters the fit estimated (zeros elsewhere):
    standard deviations of 5 % of each estimate, the first and the last correlated at -0.3,
    the others at 0.6 with the first and 0.2 with each other."""
    estimated = [i for i, k in enumerate(NAMES) if k not in fitted.held]
    sd = np.array([0.05 * fitted.values[NAMES[i]] for i in estimated])
    corr = np.full((len(sd), len(sd)), 0.2)
    corr[0, :] = corr[:, 0] = 0.6
    corr[0, -1] = corr[-1, 0] = -0.3
    np.fill_diagonal(corr, 1.0)
    assert np.linalg.eigvalsh(corr).min() > 0
    cov = np.zeros((9, 9))
    cov[np.ix_(estimated, estimated)] = corr * np.outer(sd, sd)
    return cov


# --------------------------------------------------------------------------- #
# The sidecar
# --------------------------------------------------------------------------- #


def test_the_sidecar_holds_the_fit_and_reads_back(fitted, tmp_path):
    text = sidecar_text(fitted)
    assert text == sidecar_text(fitted)  # deterministic
    path = tmp_path / SIDECAR
    path.write_text(text)
    found = load_identified(path)
    assert found.values == {k: fitted.values[k] for k in NAMES}
    assert found.robot.digest() == json.loads(text)["robot_sha256"]
    assert all(abs(getattr(found.robot, k) / fitted.values[k] - 1) < 1e-6 for k in NAMES)  # seven digits
    estimated = [k for k in NAMES if k not in fitted.held]
    assert list(found.names) == estimated and len(estimated) >= 2
    cov = fitted.covariance_physical
    idx = [NAMES.index(k) for k in estimated]
    assert np.allclose(found.covariance, cov[np.ix_(idx, idx)], rtol=1e-12, atol=0)
    held = [NAMES.index(k) for k in fitted.held]
    assert np.all(cov[held] == 0) and np.all(cov[:, held] == 0)
    # the sidecar's standard deviations are the robot file's intervals / 1.96
    for k, var in zip(estimated, np.diag(found.covariance)):
        assert np.isclose(1.959963984540054 * np.sqrt(var), fitted.intervals[k], rtol=1e-9)


@pytest.mark.parametrize("change, why", [
    ({"format": "something else"}, "format"),
    ({"names": list(reversed(NAMES))}, "names"),
    ({"estimates": "negative R_a"}, "estimates"),
    ({"covariance_physical": "asymmetric"}, "symmetric"),
    ({"covariance_physical": "indefinite"}, "positive semi-definite"),
    ({"covariance_physical": "held"}, "which was held"),
    ({"covariance_physical": "zero"}, "at least one parameter"),
    ({"robot_toml": "m = -1\n"}, "robot_toml"),
])
def test_a_bad_sidecar_is_refused_in_one_line(fitted, tmp_path, change, why):
    doc = json.loads(sidecar_text(fitted))
    key, value = next(iter(change.items()))
    cov = np.array(doc["covariance_physical"])
    estimated = [NAMES.index(k) for k in NAMES if k not in fitted.held]
    if value == "negative R_a":
        value = {**doc["estimates"], "R_a": -0.5}
    elif value == "asymmetric":
        cov[estimated[0], estimated[1]] += 1e-3 * np.sqrt(cov[estimated[0], estimated[0]] * cov[estimated[1],
                                                                                             estimated[1]]) + 1e-9
        value = cov.tolist()
    elif value == "indefinite":
        a, b = estimated[:2]
        cov[a, b] = cov[b, a] = 2 * np.sqrt(cov[a, a] * cov[b, b])
        value = cov.tolist()
    elif value == "held":
        h = NAMES.index(next(iter(fitted.held)))
        cov[h, h] = 1.0
        value = cov.tolist()
    elif value == "zero":
        value = np.zeros((9, 9)).tolist()
    doc[key] = value
    path = tmp_path / SIDECAR
    path.write_text(json.dumps(doc))
    with pytest.raises(ConfigError) as err:
        load_identified(path, where="study.toml")
    line = err.value.line()
    assert err.value.field == "uncertainty.identified" and why in line and "\n" not in line, line


def test_identify_out_writes_the_sidecar_beside_the_robot_file(fitted, default_fmus, cli, tmp_path):
    from test_identify import load_robot_path, write_log

    t, u, phi = plant_log(default_fmus["omr_plant"], load_robot(), {}, seconds=15.0)
    path = tmp_path / "log.csv"
    write_log(path, t, u, phi)
    out = tmp_path / "out"
    res = cli("identify", "--robot", str(load_robot_path()), "--log", str(path), "--out", str(out))
    assert res.code == 0, res.err
    found = load_identified(out / SIDECAR)
    assert found.robot.digest() == load_robot(out / "robot.toml").digest()
    assert json.loads((out / SIDECAR).read_text())["robot_toml"] == (out / "robot.toml").read_text()


# --------------------------------------------------------------------------- #
# Study draws
# --------------------------------------------------------------------------- #


def test_the_draws_have_the_files_mean_and_covariance(fitted, tmp_path):
    """4096 Sobol points through the normal's inverse CDF and the covariance's root: the
    sample mean and covariance of the drawn parameters are the file's (the draws are
    correlated as the file says), the held parameters are the plant's base values, and
    the design is the same for the same seed and another for another."""
    cov = known_covariance(fitted)
    sidecar = write_sidecar(tmp_path / SIDECAR, fitted, cov)
    spec = load_study(study_file(tmp_path, sidecar, samples=4096))
    found = spec.identified
    assert spec.recorded[-len(found.names):] == list(found.names)
    values, redrawn = designed(spec)
    assert not redrawn
    x = values[:, -len(found.names):]
    sd = np.sqrt(np.diag(found.covariance))
    assert np.all(np.abs(x.mean(axis=0) - found.mean) < 0.02 * sd), (x.mean(axis=0), found.mean)
    sample = np.cov(x.T)
    assert np.all(np.abs(sample - found.covariance) < 0.03 * np.outer(sd, sd)), (sample, found.covariance)
    assert np.corrcoef(x.T)[0, -1] == pytest.approx(-0.3, abs=0.03)
    for k in NAMES:
        assert spec.plant_base[k] == fitted.values[k]
    assert np.array_equal(design(spec), values)
    other = load_study(study_file(tmp_path / "other", sidecar, samples=4096, seed=6))
    assert not np.array_equal(design(other), values)


def test_draws_that_are_not_physical_are_drawn_again_and_named(fitted, tmp_path):
    cov = known_covariance(fitted) * 400  # standard deviations of 100 %: many draws <= 0
    sidecar = write_sidecar(tmp_path / SIDECAR, fitted, cov)
    spec = load_study(study_file(tmp_path, sidecar, samples=64))
    values, redrawn = designed(spec)
    assert redrawn and all(bad for _, bad in redrawn)
    assert np.all(values[:, -len(spec.identified.names):] > 0)
    again, redrawn_again = designed(spec)
    assert np.array_equal(again, values) and redrawn_again == redrawn  # deterministic by the seed
    text = "\n".join(identified_lines(spec))
    assert f"{len(redrawn)} of the 64 draws were not physical" in text
    assert f"sample {redrawn[0][0]}: {', '.join(redrawn[0][1])}" in text


@pytest.mark.parametrize("extra, key", [
    ("[parameters.R_a]\ndistribution = \"uniform\"\nlow = 0.9\nhigh = 1.1\nrelative = true\n", "parameters.R_a"),
    ("[mismatch.factors]\nm = 1.1\n", "mismatch"),
])
def test_a_study_refuses_what_contradicts_its_identified_robot(fitted, tmp_path, extra, key):
    sidecar = write_sidecar(tmp_path / SIDECAR, fitted)
    path = study_file(tmp_path, sidecar, extra=extra)
    with pytest.raises(ConfigError) as err:
        load_study(path)
    assert err.value.field == key, err.value.line()
    path.write_text(path.read_text().replace("[uncertainty]", "[uncertainty]\nscale = 2"))
    with pytest.raises(ConfigError) as err:
        load_study(path)
    assert err.value.field == "uncertainty.scale"


def test_the_draws_from_the_fits_own_covariance_have_it(fitted, tmp_path):
    """The fit's own sidecar, untouched (standard deviations from 0.001 % to 0.04 % of the
    estimates, correlations up to about -0.7 on this log): 4096 draws have its standard
    deviations and correlations."""
    sidecar = tmp_path / SIDECAR
    sidecar.write_text(sidecar_text(fitted))
    spec = load_study(study_file(tmp_path, sidecar, samples=4096))
    found = spec.identified
    values, _ = designed(spec)
    x = values[:, -len(found.names):]
    sd = np.sqrt(np.diag(found.covariance))
    assert np.all(np.abs(x.std(axis=0, ddof=1) / sd - 1) < 0.03), (x.std(axis=0), sd)
    corr = found.covariance / np.outer(sd, sd)
    assert np.all(np.abs(np.corrcoef(x.T) - corr) < 0.03), (np.corrcoef(x.T), corr)


def test_the_study_verb_refuses_a_damaged_sidecar_in_one_line(fitted, cli, tmp_path):
    sidecar = tmp_path / SIDECAR
    sidecar.write_text(sidecar_text(fitted)[:-200])  # cut short, as by a full disk
    res = cli("study", str(study_file(tmp_path, sidecar)), "--out", str(tmp_path / "out"))
    assert res.code == 2 and len(res.err.strip().splitlines()) == 1, res.err
    assert "uncertainty.identified" in res.err and "JSON" in res.err and "Traceback" not in res.err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_a_study_over_the_identified_robot_runs(fitted, tmp_path):
    """Two samples of POFC on a 2-s circle, in process: each run's plant has the drawn
    parameters (recorded as p.NAME), the summary says where they came from."""
    sidecar = write_sidecar(tmp_path / SIDECAR, fitted, known_covariance(fitted))
    spec = load_study(study_file(tmp_path, sidecar, samples=2))
    fmus = build_study_fmus(spec, tmp_path / "fmus")
    out = tmp_path / "out"
    run_study(spec, out, workers=0, fmus=fmus, progress=open("/dev/null", "w"))
    rows = pq.read_table(out / "results.parquet").to_pylist()
    values = design(spec)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    for row, drawn in zip(rows, values):
        for name, v in zip(spec.recorded, drawn):
            assert row[f"p.{name}"] == v
    assert rows[0]["MAE_xy@steady"] != rows[1]["MAE_xy@steady"]
    summary = (out / "summary.md").read_text()
    assert "Drawn jointly from the identified covariance" in summary
