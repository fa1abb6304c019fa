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
