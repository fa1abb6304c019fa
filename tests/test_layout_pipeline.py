"""Every stage for any wheel layout: the three built-in robots and a fourth layout
written only here, from the robot file through the certificate, the C controllers and
the FMUs to a co-simulated circle.

The oracles are independent of omr_codegen: the closed form of test_layouts.py for the
model, and tests/reference.py (B from the rolling-constraint Jacobian, the ZOH by
SciPy, the allocation by NumPy's pseudo-inverse) for the controllers.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from cbuild import compile_shared
from omr_codegen.certificate import certify_pipeline
from omr_codegen.cosim import simulate
from omr_codegen.metrics import run_indices
from omr_codegen.model import derive, robot_layout
from omr_codegen.passivity import certify
from omr_codegen.pipeline import build_fmus_for, default_controller, generate_for, lowered_for
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import RobotSpec, load_controller, load_robot
from reference import PofcReference, layout_J, rac_reference
from test_controller_c import random_sequence
from test_layouts import _zero, assert_equal_at_random_points, closed_form

# Tier: `make test-all` only (every example layout through the whole pipeline).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "src" / "omr_codegen" / "data" / "examples"

#: Written only here: three omni wheels, irregular (not 120 degrees apart, at two
#: distances), one of them with rollers at 30 degrees.
FOURTH = """\
schema = 2
m = 12.0
I_v = 0.4
r = 0.05
I_0 = 2.0e-5
k_t = 0.03
k_b = 0.03
n = 20.0
b_0 = 1.0e-4
R_a = 0.8

[[wheel]]
angle_deg = 0.0
distance = 0.2
heading_deg = 90.0

[[wheel]]
angle_deg = 135.0
distance = 0.15
heading_deg = 225.0
roller_deg = 30.0

[[wheel]]
x = -0.05
y = -0.18
heading_deg = 330.0
"""


def _robot(name: str, tmp_path_factory) -> RobotSpec:
    if name == "paper":
        return load_robot()
    if name == "fourth":
        path = tmp_path_factory.mktemp("fourth") / "fourth.toml"
        path.write_text(FOURTH)
        return load_robot(path)
    return load_robot(EXAMPLES / f"{name}.toml")


ROBOTS = ("paper", "ssl", "mecanum", "fourth")


@pytest.fixture(scope="module", params=ROBOTS)
def robot(request, tmp_path_factory):
    return _robot(request.param, tmp_path_factory)


@pytest.fixture(scope="module")
def controller(robot):
    """What every verb uses for the robot: the paper's gains for the paper's robot,
    designed gains for the others."""
    return default_controller(robot, model=derive(robot))


def wheels_of(robot: RobotSpec) -> list[tuple[float, float, float, float]]:
    """The layout as floats (x, y, heading, roller), for the NumPy references."""
    return [(*w.position(), math.radians(float(w.heading_deg)), math.radians(float(w.roller_deg)))
            for w in robot.layout()]


def test_the_derived_model_equals_the_closed_form(robot):
    """Equal at random parameters, poses and rates to 40 digits (the SSL robot's 31 and
    59 degree angles have no radical form, so SymPy's simplify cannot decide the
    difference; test_layouts.py checks round-angle layouts symbolically)."""
    import random

    model = derive(robot)
    assert model.B.shape == (3, robot.wheel_count)
    assert_equal_at_random_points(model.matrices(), closed_form(robot_layout(robot)), random.Random(robot.wheel_count))


def test_the_certificate_holds_and_fails_for_broken_models(robot):
    model = derive(robot)
    assert certify(model, robot).holds
    bad_C = certify(dataclasses.replace(model, C=model.C + model.M * sp.Symbol("dx", real=True)), robot)
    assert not {c.name: c for c in bad_C.checks}["Mdot - 2C skew-symmetric"].holds
    # every motor driving along the first wheel's line: B of rank 1
    B = sp.Matrix.hstack(*[model.B[:, 0]] * model.B.cols)
    assert not {c.name: c for c in certify(dataclasses.replace(model, B=B)).checks}["B full row rank"].holds
    assert not {c.name: c for c in certify(dataclasses.replace(model, D=-model.D)).checks}["D positive definite"].holds


class Controllers:
    """ctypes view of the generated omr_pofc / omr_rac of one robot, N motors."""

    def __init__(self, tree: Path, out: Path, nx: int, nu: int):
        src = tree / "controller"
        self.lib = ctypes.CDLL(str(compile_shared([src / "omr_pofc.c", src / "omr_rac.c"], out / "libctrl.so")))
        self.nx, self.nu = nx, nu

        class Pofc(ctypes.Structure):
            _fields_ = [("xhat", ctypes.c_double * nx), ("u", ctypes.c_double * nu)]

        class Rac(ctypes.Structure):
            _fields_ = [("u", ctypes.c_double * nu)]

        self.Pofc, self.Rac = Pofc, Rac

    def pofc_run(self, q, q_d):
        c, D3, U = self.Pofc(), ctypes.c_double * 3, ctypes.c_double * self.nu
        self.lib.omr_pofc_init(ctypes.byref(c))
        out = []
        for k in range(len(q)):
            u = U()
            assert self.lib.omr_pofc_step(ctypes.byref(c), D3(*q[k]), D3(*q_d[k]), u) == 0
            out.append((np.array(u), np.array(c.xhat)))
        return out

    def rac(self, *vectors):
        c, D3, U = self.Rac(), ctypes.c_double * 3, ctypes.c_double * self.nu
        u = U()
        assert self.lib.omr_rac_step(ctypes.byref(c), *[D3(*v) for v in vectors], u) == 0
        return np.array(u)


def relative_error(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1.0))


def test_the_c_equals_an_independent_numpy_pofc_and_rac(robot, controller, tmp_path):
    generate_for(robot, controller, tmp_path / "gen")
    header = (tmp_path / "gen" / "controller" / "omr_pofc.h").read_text()
    assert f"#define OMR_POFC_NU {robot.wheel_count} " in header
    assert "#define OMR_API_VERSION 2" in (tmp_path / "gen" / "controller" / "omr_status.h").read_text()
    nx = 3 * (controller.pofc.order + 2)
    lib = Controllers(tmp_path / "gen", tmp_path, nx, robot.wheel_count)
    wheels = wheels_of(robot)
    g = controller.pofc
    ref = PofcReference(None, g.Lambda, g.K_d, g.omega_o, g.order, controller.T_s, controller.u_max,
                        B_of=lambda theta: layout_J(theta, wheels).T, b_hat=g.b_hat)
    q, q_d = random_sequence(np.random.default_rng(11))
    us, us_ref, xs, xs_ref = [], [], [], []
    for (u, x), k in zip(lib.pofc_run(q, q_d), range(len(q))):
        u_ref, _ = ref.step(q[k], q_d[k])
        us.append(u), us_ref.append(u_ref), xs.append(x), xs_ref.append(ref.state_quantity_major())
    assert np.mean(np.abs(np.array(us_ref)) >= controller.u_max) > 0.02, "the sequence must saturate"
    assert relative_error(us, us_ref) < 1e-12
    assert relative_error(xs, xs_ref) < 1e-12
    # RAC on the same poses, with velocities and reference rates
    rng = np.random.default_rng(5)
    params = robot.parameters()
    worst, saturated = 0.0, 0
    for k in range(0, len(q), 10):
        dq, dq_d, ddq_d = rng.uniform(-1, 1, (3, 3))
        u = lib.rac(q[k], dq, q_d[k], dq_d, ddq_d)
        u_ref = rac_reference(params, controller.rac.K_p, controller.rac.K_d, controller.u_max,
                              q[k], dq, q_d[k], dq_d, ddq_d, wheels=wheels)
        saturated += np.any(np.abs(u_ref) >= controller.u_max)
        worst = max(worst, relative_error(u, u_ref))
    assert saturated > 0, "RAC must saturate on some steps"
    assert worst < 1e-9  # the reference's Jdot is a central difference (error ~1e-10)


@pytest.fixture(scope="module")
def fmus(robot, controller, tmp_path_factory):
    return build_fmus_for(robot, controller, tmp_path_factory.mktemp("fmus")).fmus


def test_the_fmus_validate_clean_and_carry_the_layout(robot, fmus):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    for path in fmus.values():
        assert validate_fmu(str(path)) == [], path.name
    plant = {v.name: v for v in read_model_description(str(fmus["omr_plant"])).modelVariables}
    for i, (x, y, h, rho) in enumerate(wheels_of(robot), start=1):
        assert float(plant[f"wheel{i}_x"].start) == pytest.approx(x, abs=1e-15)
        assert float(plant[f"wheel{i}_heading"].start) == pytest.approx(h, abs=1e-15)
        assert plant[f"u{i}"].causality == "input"
    assert f"u{robot.wheel_count + 1}" not in plant
    for ident in ("omr_pofc", "omr_rac"):
        outs = [v.name for v in read_model_description(str(fmus[ident])).modelVariables if v.causality == "output"]
        assert [o for o in outs if o.startswith("u")] == [f"u{i}" for i in range(1, robot.wheel_count + 1)]


#: "Tracks the circle": over the steady window the mean absolute position error is below
#: 5 cm (the circle's radius is 0.8 m) and the heading error below 0.1 rad.
TRACKS = (0.05, 0.1)


@pytest.mark.parametrize("which", ["pofc", "rac"])
def test_each_robot_tracks_the_circle(robot, fmus, which):
    """Each robot with the controller every verb gives it (designed gains for all but the
    paper's): the SSL robot's POFC, unstable with the paper's M = I, now tracks too."""
    sc = load_scenario("circle")
    run = simulate(sc, which, fmus)
    steady = next(w for w in run_indices(run.data, sc.all_windows()) if w.name == "steady")
    assert steady.MAE_xy < TRACKS[0] and steady.MAE_theta < TRACKS[1], (steady.MAE_xy, steady.MAE_theta)


@pytest.mark.parametrize("which, rac_velocity", [("pofc", "exact"), ("rac", "exact"), ("rac", "differenced")])
def test_the_native_master_gives_fmpys_bits(robot, fmus, which, rac_velocity):
    """The native master (C) and FMPy's (the reference) on the circle: the same record,
    every signal bit for bit (or, where a run fails, the same error line)."""
    from omr_codegen.errors import FmuError

    sc = load_scenario("circle")
    outcomes = []
    for master in ("native", "fmpy"):
        try:
            run = simulate(sc, which, fmus, rac_velocity=rac_velocity, master=master)
            outcomes.append({n: run.data[n].view(np.uint64).tobytes() for n in run.data.dtype.names})
        except FmuError as exc:
            outcomes.append(exc.line())
    assert outcomes[0] == outcomes[1]


def test_a_layout_the_robot_cannot_be_driven_with_is_one_line(tmp_path):
    import subprocess
    import sys

    shared = FOURTH.split("[[wheel]]")[0]
    cases = {
        "two wheels": shared + "[[wheel]]\nangle_deg = 0.0\ndistance = 0.2\nheading_deg = 90.0\n" * 2,
        "all one way": shared + "".join(f"[[wheel]]\nangle_deg = {a}.0\ndistance = 0.2\nheading_deg = 0.0\n"
                                        for a in (0, 120, 240)),
        "all through the centre": shared + "".join(
            f"[[wheel]]\nangle_deg = {a}.0\ndistance = 0.2\nheading_deg = {a}.0\n" for a in (0, 120, 240)),
        "roller at 90": FOURTH.replace("roller_deg = 30.0", "roller_deg = 90.0"),
        "roller near 90": FOURTH.replace("roller_deg = 30.0", "roller_deg = 89.9999999"),
        "parallel via 180": shared + "".join(f"[[wheel]]\nangle_deg = {a}.0\ndistance = 0.2\nheading_deg = {h}.0\n"
                                             for a, h in ((0, 0), (120, 180), (240, 360))),
        "radial via 360": shared + "".join(f"[[wheel]]\nangle_deg = {a}.0\ndistance = 0.2\nheading_deg = {h}.0\n"
                                           for a, h in ((0, 360), (120, 300), (240, 60))),
        "schema as a float": FOURTH.replace("schema = 2", "schema = 2.0"),
        "L_0 beside wheels": FOURTH.replace("R_a = 0.8", "R_a = 0.8\nL_0 = 0.2"),
        "misspelled key": FOURTH.replace("heading_deg = 225.0", "heading_dge = 225.0"),
    }
    expected = {"two wheels": "wheel", "all one way": "one direction", "all through the centre": "cannot turn",
                "roller at 90": "wheel[2].roller_deg", "L_0 beside wheels": "L_0",
                "roller near 90": "wheel[2].roller_deg", "parallel via 180": "one direction",
                "radial via 360": "cannot turn", "schema as a float": "schema",
                "misspelled key": "wheel[2].heading_dge = 225.0: expected one of the known keys"}
    for name, text in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.toml"
        path.write_text(text)
        proc = subprocess.run([sys.executable, "-m", "omr_codegen", "verify", "--robot", str(path)],
                              capture_output=True, text=True)
        assert proc.returncode == 2, (name, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and "Traceback" not in proc.stderr, proc.stderr
        assert expected[name] in proc.stderr, (name, proc.stderr)


def test_the_paper_layout_as_wheel_tables_is_the_same_controller(tmp_path):
    """The paper's robot written as three polar [[wheel]] tables: eq. 1 exactly, the same
    gains and numerically the same controller."""
    text = "schema = 2\n" + "".join(f"{k} = {v!r}\n" for k, v in load_robot().parameters().items() if k != "L_0")
    text += "".join(f"[[wheel]]\nangle_deg = {a}.0\ndistance = 0.192\nheading_deg = {a + 90}.0\n"
                    for a in (30, 150, 270))
    path = tmp_path / "paper_wheels.toml"
    path.write_text(text)
    tables, paper = load_robot(path), load_robot()
    at = {sp.Symbol("L_0", positive=True): sp.Rational("0.192")}
    for key, mat in derive(paper).matrices().items():
        assert _zero(mat.subs(at) - derive(tables).matrices()[key]), key
    controller = load_controller()
    a, b = lowered_for(paper, controller), lowered_for(tables, controller)
    assert certify_pipeline(b).holds
    rng = np.random.default_rng(3)
    x = rng.uniform(-1, 1, 3 * (controller.pofc.order + 2))
    for _ in range(20):
        q, q_d = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        for ua, ub in zip(a.pofc(x, q, q_d), b.pofc(x, q, q_d)):
            assert relative_error(np.array(ub), np.array(ua)) < 1e-14
        args = [rng.uniform(-1, 1, 3) for _ in range(5)]
        assert relative_error(np.array(b.rac(*args)), np.array(a.rac(*args))) < 1e-13
