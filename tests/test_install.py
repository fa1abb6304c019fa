"""A non-editable install generates from outside the source tree (0.1's wheel had no
templates, so only an editable install could generate)."""

from __future__ import annotations

import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

# Tier: `make test-all` only (a wheel build and a fresh venv).
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def tracked_copy(dest: Path) -> Path:
    """The files git tracks, copied to ``dest``: setuptools' in-tree ``build/`` keeps
    files of earlier builds (a template since deleted would ship again), so the
    wheel is built from what a fresh clone has."""
    import shutil

    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, check=True, capture_output=True).stdout
    for name in filter(None, names.decode().split("\0")):
        if (ROOT / name).is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, dest / name)
    return dest


def test_a_wheel_installed_into_a_fresh_venv_generates(tmp_path):
    wheels = tmp_path / "wheels"
    source = tracked_copy(tmp_path / "source")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(wheels), str(source)], check=True, capture_output=True, timeout=600)
    (wheel,) = wheels.glob("omr_codegen-*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    templates = sorted(n for n in names if "/templates/" in n)
    shipped = sorted("omr_codegen/" + str(p.relative_to(source / "src" / "omr_codegen"))
                     for p in (source / "src" / "omr_codegen" / "templates").rglob("*") if p.is_file())
    assert shipped
    assert templates == shipped
    studies = sorted(p.name for p in (source / "src" / "omr_codegen" / "data" / "studies").glob("*.toml"))
    assert studies and sorted(n.rpartition("/")[2] for n in names if n.startswith("omr_codegen/data/studies/")) \
        == studies
    package = sorted(p.name for p in (source / "src" / "omr_codegen" / "study").glob("*.py"))
    assert sorted(n.rpartition("/")[2] for n in names if n.startswith("omr_codegen/study/")) == package

    # A fresh venv: its own site-packages holds the wheel; the dependencies come from
    # this interpreter's site-packages (added by a .pth, which does not run this
    # checkout's editable-install hook), so nothing of the source tree is importable.
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=600)
    site = venv / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--target", str(site),
                    str(wheel)], check=True, capture_output=True, timeout=600)
    (site / "zz_dependencies.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    python = venv / "bin" / "python"
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run([str(python), "-c", "import omr_codegen, omr_codegen.emit as e; "
                            "print(omr_codegen.__file__); print(e.TEMPLATES)"],
                           cwd=work, capture_output=True, text=True, check=True, timeout=600).stdout.split()
    assert all(Path(p).is_relative_to(site) for p in where), where
    quick = subprocess.run([str(python), "-c", "from omr_codegen.study import load_study; "
                            "print(load_study('quick').where)"], cwd=work, capture_output=True, text=True, timeout=600)
    assert quick.returncode == 0 and Path(quick.stdout.strip()).is_relative_to(site), quick.stderr
    # The JSON Schemas ship, and a printed robot file names the installed one by absolute URI.
    assert sorted(n.rpartition("/")[2] for n in names if n.startswith("omr_codegen/data/schemas/")) == \
        ["controller.json", "robot.json", "scenario.json", "study.json"]
    printed = subprocess.run([str(python), "-m", "omr_codegen", "robot"], cwd=work, capture_output=True, text=True,
                             timeout=600)
    schema_file = Path(printed.stdout.splitlines()[0].removeprefix("#:schema file://"))
    assert schema_file.is_relative_to(site) and schema_file.is_file(), printed.stdout.splitlines()[0]
    proc = subprocess.run([str(python), "-m", "omr_codegen", "generate", "--out", "out"], cwd=work,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    # The installed generator produces exactly the checked-in tree.
    from omr_codegen.fmu import model_identifier
    from omr_codegen.spec import load_robot

    plant = model_identifier("plant", load_robot())
    for rel in ("controller/omr_pofc.h", "controller/omr_pofc.c", f"fmu/{plant}/sources/fmi2_glue.c"):
        assert (work / "out" / rel).read_bytes() == (ROOT / "generated" / rel).read_bytes(), rel
