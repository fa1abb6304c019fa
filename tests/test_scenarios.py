"""Shipped and user scenarios: the paper's references, strict validation."""

from __future__ import annotations

import math

import numpy as np
import pytest

from omr_codegen.errors import ConfigError
from omr_codegen.scenarios import load_scenario


def test_circle_is_the_papers():
    s = load_scenario("circle")
    q, dq, _ = s.reference(np.array([0.0, 7.5, 10.0, 20.0]))
    assert q[0, 0] == pytest.approx(0.8) and q[1, 1] == pytest.approx(0.8)  # quarter circle at 7.5 s
    assert q[2, 2] == 0.0 and q[2, 3] == pytest.approx(0.35 * 10)
    assert dq[1, 0] == pytest.approx(0.8 * math.pi / 15)
    assert s.initial == {"x0": 0.8, "y0": 0.0, "theta0": 0.0} and s.duration == 30.0
    assert s.payload is None


def test_lemniscate_is_the_papers():
    s = load_scenario("lemniscate")
    q, _, _ = s.reference(np.array([0.0, 10.0, 50.0]))
    assert q[0, 1] == pytest.approx(0.4 * math.cos(math.pi / 40 * 10))
    assert q[1, 1] == pytest.approx(0.4 * math.sin(math.pi / 20 * 10))
    assert q[2, 2] == pytest.approx(math.pi / 40 * 10)
    assert s.payload == {"mass": 70.0, "inertia": 2.1, "time": 60.0}
    assert ("after_payload", 60.0, 120.0) in s.windows
    assert s.plant_parameters(payload=False).get("payload_mass") is None


def test_reference_derivatives_are_consistent():
    s = load_scenario("lemniscate")
    t = np.linspace(41, 100, 500)
    q, dq, ddq = s.reference(t)
    inner = slice(1, -1)  # np.gradient is first order at the ends
    assert np.allclose(np.gradient(q, t, axis=1)[:, inner], dq[:, inner], atol=1e-4)
    assert np.allclose(np.gradient(dq, t, axis=1)[:, inner], ddq[:, inner], atol=1e-4)


@pytest.mark.parametrize("edit, field", [
    (("c_roll = 0.02", "c_roll = -0.02"), "plant.c_roll"),
    (("ax = 0.8", "ax = nan"), "reference.ax"),
    (("x0 = 0.8", "x_0 = 0.8"), "initial.x_0"),
    (("duration = 30.0", "duration = -1.0"), "duration"),
    (("steady = [15.0, 30.0]", "steady = [15.0, 40.0]"), "windows.steady"),
])
def test_bad_scenario_files_name_the_field(tmp_path, edit, field):
    from importlib import resources

    text = resources.files("omr_codegen.data").joinpath("scenarios/circle.toml").read_text()
    assert edit[0] in text
    path = tmp_path / "s.toml"
    path.write_text(text.replace(edit[0], edit[1]))
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert info.value.field == field


def test_unknown_scenario_name():
    with pytest.raises(ConfigError, match="circle, lemniscate"):
        load_scenario("square")


def test_a_bare_name_is_the_shipped_scenario_and_a_path_is_a_file(tmp_path, cli, monkeypatch):
    """Issue 20, item 15: one rule for every name. `simulate --scenario circle` is the
    shipped circle even with a ./circle of the user's; `./circle` is that path (here a
    directory, refused as one); a scenario file without .toml is named by a path
    (`./mine`), and its bare name `mine` is refused in one line saying so."""
    from importlib import resources

    monkeypatch.chdir(tmp_path)
    (tmp_path / "circle").mkdir()
    text = resources.files("omr_codegen.data").joinpath("scenarios/circle.toml").read_text()
    (tmp_path / "mine").write_text(text.replace("duration = 30.0", "duration = 40.0"))
    assert load_scenario("circle").duration == 30.0 and load_scenario("circle").name == "circle"
    assert load_scenario("./mine").duration == 40.0 and load_scenario(tmp_path / "mine").duration == 40.0
    (tmp_path / "circle.toml").write_text(text.replace("duration = 30.0", "duration = 35.0"))
    assert load_scenario("circle.toml").duration == 35.0  # a .toml ending: the file
    for name, says in (("mine", "--scenario = 'mine': expected a shipped scenario (circle, lemniscate) or a scenario "
                                "file: a path with a '/' or a name ending in .toml (./mine for the file of that name)"),
                       ("./circle", "expected a regular TOML file (not a directory")):
        r = cli("simulate", "--scenario", name, "--controller", "pofc", "--out", "out")
        lines = r.err.strip().splitlines()
        assert r.code == 2 and len(lines) == 1 and says in lines[0], (name, r.err)
    assert not (tmp_path / "out").exists()


def _edited(tmp_path, name: str, edit) -> "object":
    import tomllib
    from importlib.resources import files

    table = tomllib.loads((files("omr_codegen") / "data" / "scenarios" / f"{name}.toml").read_text())
    edit(table)
    lines = [f"{k} = {v!r}" for k, v in table.items() if not isinstance(v, dict)]
    for section, sub in table.items():
        if isinstance(sub, dict):
            lines.append(f"[{section}]")
            lines += [f"{k} = {v!r}".replace("'", '"') for k, v in sub.items()]
    path = tmp_path / f"{name}_edited.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_window_between_two_samples_is_refused_by_key(tmp_path):
    from omr_codegen.scenarios import check_sampling

    path = _edited(tmp_path, "circle", lambda t: t["windows"].update(blink=[15.001, 15.009]))
    scenario = load_scenario(path)
    with pytest.raises(ConfigError) as info:
        check_sampling(scenario, 0.01)
    assert "windows.blink" in info.value.line() and str(path) in info.value.line()
    check_sampling(scenario, 0.001)  # at 1 ms it holds samples


@pytest.mark.parametrize("windows, needle", [("steady", "[windows]"), ({"steady": "15-30"}, "windows.steady"),
                                             ({"steady": [15, 40]}, "windows.steady"),
                                             ({"steady": [20, 15]}, "windows.steady")])
def test_windows_of_the_wrong_shape_are_refused_by_key(tmp_path, windows, needle):
    def edit(table):
        del table["windows"]
        if isinstance(windows, dict):
            table["windows"] = windows
        else:
            table["windows_marker"] = None

    path = _edited(tmp_path, "circle", edit)
    text = path.read_text().replace("windows_marker = None", f"windows = {windows!r}".replace("'", '"'))
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert needle in info.value.line()


def test_a_payload_after_the_run_is_a_warning(tmp_path):
    path = _edited(tmp_path, "lemniscate", lambda t: t["payload"].update(time=130.0))
    scenario = load_scenario(path)
    (warning,) = scenario.warnings
    assert "payload.time = 130" in warning and "never applies" in warning
    assert load_scenario("lemniscate").warnings == ()
