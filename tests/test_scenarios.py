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
