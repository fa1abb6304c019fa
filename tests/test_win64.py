"""Windows: every FMU's win64 DLL (mingw-w64) and the native master cross-built for win64,
run under wine against the linux64 run; and the FMU build with both platforms stays
byte-identical."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from omr_codegen import native_master
from omr_codegen.cosim import closed_loop, plan_loop
from omr_codegen.fmu.compiler import PLATFORMS
from omr_codegen.native_master import NativeSlave
from omr_codegen.scenarios import load_scenario
from test_native_master import same_bits

WINE = native_master.find_wine()
windows = pytest.mark.skipif(not (PLATFORMS["win64"].available() and WINE),
                             reason="needs mingw-w64 (Debian's gcc-mingw-w64-x86-64) and wine (wine64); "
                             ".ci/run installs both")


@pytest.fixture(scope="module")
def win64_fmus(tmp_path_factory):
    """The paper robot's plant and controllers with linux64 and win64 binaries (the
    FMUs `omr-codegen fmu` writes where mingw-w64 is installed)."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.emit import make_stamp
    from omr_codegen.fmu import compile_fmus
    from omr_codegen.pipeline import lowered_for
    from omr_codegen.spec import load_controller, load_robot

    robot, controller = load_robot(), load_controller()
    lowered = lowered_for(robot, controller)
    stamp = make_stamp(robot, controller, certify_pipeline(lowered))
    return compile_fmus(lowered, stamp, tmp_path_factory.mktemp("win64"), platforms=("linux64", "win64"))


def _unpack(fmu: Path, to: Path) -> tuple[dict[str, Path], str]:
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(to)
    md = read_model_description(str(to))
    ident = md.coSimulation.modelIdentifier
    return {"linux64": to / "binaries" / "linux64" / f"{ident}.so",
            "win64": to / "binaries" / "win64" / f"{ident}.dll"}, md.guid


@windows
@pytest.mark.parametrize("controller", ["pofc", "rac"])
def test_the_win64_binaries_follow_the_linux64_run_under_wine(win64_fmus, controller, tmp_path, monkeypatch):
    """Every FMU carries binaries/win64/<id>.dll; the master cross-built for win64 runs
    the circle on them under wine, and the trajectory is the linux64 run's within
    1e-9 m (and rad): only the libm differs. The linux64 build of the same program
    gives the linux64 library's run bit for bit, so the two programs run one loop."""
    monkeypatch.setenv("WINEPREFIX", str(tmp_path / "wine"))
    sc = load_scenario("circle")
    (plant_bin, plant_guid), (ctrl_bin, ctrl_guid) = (_unpack(win64_fmus[f"omr_{name}"], tmp_path / name)
                                                      for name in ("plant", controller))
    for binaries in (plant_bin, ctrl_bin):
        assert binaries["win64"].read_bytes()[:2] == b"MZ"  # a PE image
    with NativeSlave(win64_fmus["omr_plant"]) as plant, NativeSlave(win64_fmus[f"omr_{controller}"]) as ctrl:
        linux = closed_loop(plant, ctrl, controller, sc.reference, sc.duration, sc.plant_parameters(True))
        plans = [plan_loop(plant, ctrl, controller, sc.reference, sc.duration, sc.plant_parameters(True))
                 for _ in range(2)]
        arrays = [plan.native_arrays(plant, ctrl) for plan in plans]
    guids = (plant_guid, ctrl_guid)
    linux_program = native_master.compile_master(tmp_path / "linux64", "linux64", "program")
    native_master.run_program(linux_program, (plant_bin["linux64"], ctrl_bin["linux64"]), guids, arrays[0],
                              tmp_path / "linux64")
    assert same_bits(plans[0].record(), linux)
    windows_program = native_master.compile_master(tmp_path / "win64", "win64", "program")
    assert windows_program.read_bytes()[:2] == b"MZ"
    native_master.run_program(windows_program, (plant_bin["win64"], ctrl_bin["win64"]), guids, arrays[1],
                              tmp_path / "win64", wine=WINE)
    wine = plans[1].record()
    for name in ("x", "y", "theta", "vx", "vy", "omega"):
        assert np.max(np.abs(wine[name] - linux[name])) <= 1e-9, name
    assert np.ptp(wine["x"]) > 1.5  # the circle, not a robot standing still


@pytest.mark.skipif(not PLATFORMS["win64"].available(), reason="needs mingw-w64 (Debian's gcc-mingw-w64-x86-64)")
def test_the_fmus_with_win64_binaries_are_byte_identical_when_rebuilt(win64_fmus, tmp_path):
    """Built again in another scratch directory, the plant FMU (both binaries inside) is
    the same bytes: no time stamp, no path, no image base hashed from one."""
    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.emit import make_stamp
    from omr_codegen.fmu import compile_fmus
    from omr_codegen.pipeline import lowered_for
    from omr_codegen.spec import load_controller, load_robot

    robot, controller = load_robot(), load_controller()
    lowered = lowered_for(robot, controller)
    again = compile_fmus(lowered, make_stamp(robot, controller, certify_pipeline(lowered)),
                         tmp_path / "elsewhere" / "deeper", only=("omr_plant",), platforms=("linux64", "win64"))
    names = zipfile.ZipFile(again["omr_plant"]).namelist()
    ident = again["omr_plant"].stem  # the FMU's modelIdentifier, omr_plant_<digest>
    assert names[-2:] == [f"binaries/linux64/{ident}.so", f"binaries/win64/{ident}.dll"]
    assert again["omr_plant"].read_bytes() == win64_fmus["omr_plant"].read_bytes()


def test_without_mingw_the_fmus_carry_linux64_and_say_so(cli, tmp_path, monkeypatch):
    """No mingw-w64 (OMR_MINGW_CC names no compiler): `fmu` warns in one line, the FMUs
    carry the linux64 binary only, the manifest records that, and `--fmus` takes them."""
    import json

    monkeypatch.setenv("OMR_MINGW_CC", str(tmp_path / "no-such-compiler"))
    r = cli("fmu", "--out", str(tmp_path / "fmu"))
    assert r.code == 0, r.err
    warnings = [line for line in r.err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "no win64 binary" in warnings[0] and "gcc-mingw-w64-x86-64" in warnings[0]
    built = sorted((tmp_path / "fmu").glob("*.fmu"))
    assert len(built) == 3
    for path in built:
        assert not any(n.startswith("binaries/win64/") for n in zipfile.ZipFile(path).namelist())
    record = json.loads((tmp_path / "fmu" / ".omr-manifest.json").read_text())["stages"]["fmu"]
    assert list(record["platforms"]) == ["linux64"] and record["platforms"]["linux64"].startswith("gcc")
    r = cli("simulate", "--scenario", "circle", "--controller", "rac", "--fmus", str(tmp_path / "fmu"))
    assert r.code == 0, r.err
