"""Cortex-M builds of the generated controllers, run in the Unicorn emulator (issue 12).

Needs Debian's gcc-arm-none-eabi and libnewlib-arm-none-eabi (``.ci/run`` installs
them) and the test extra's unicorn and pyelftools; without them every test here skips
and says which is missing.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import numpy as np
import pytest

import closed_loop
from omr_codegen import target
from omr_codegen.certificate import certify_inputs
from omr_codegen.pipeline import generate_for
from omr_codegen.model import derive
from omr_codegen.lower import pofc_step
from omr_codegen.scenarios import load_scenario
from omr_codegen.spec import load_controller, load_robot

_missing = target.toolchain_missing()
try:
    import elftools  # noqa: F401
    import unicorn  # noqa: F401
except ImportError as exc:  # pragma: no cover - depends on the environment
    _missing = _missing or f"{exc.name} is not installed (pip install -e '.[test]')"
# Tier: `make test-all` only (firmware builds and instruction-counting emulation).
pytestmark = [pytest.mark.slow, pytest.mark.skipif(_missing is not None, reason=f"Cortex-M tests: {_missing}")]

NX = 3 * (load_controller().pofc.order + 2)


@pytest.fixture(scope="module")
def trees(tmp_path_factory):
    robot, controller = load_robot(), load_controller()
    out = {}
    for prec in ("double", "single"):
        root = tmp_path_factory.mktemp(f"arm-{prec}")
        generate_for(robot, controller, root / "gen", precision=prec)
        out[prec] = root / "gen" / "controller"
    return out


@pytest.fixture(scope="module")
def circle(trees, tmp_path_factory):
    """The circle's closed loop through the x86 single-precision build: what the
    controller saw and returned at each of its 3000 samples."""
    work = tmp_path_factory.mktemp("circle")
    exe = closed_loop.build(trees["single"], work)
    return closed_loop.run(exe, load_robot(), load_controller(), load_scenario("circle"), 30.0, work)


def test_makefile_flags_are_the_targets(trees):
    text = (trees["single"] / "Makefile").read_text()
    assert re.search(r"^ARM_CFLAGS \?= (.*)$", text, re.M).group(1).split() == list(target.ARM_CFLAGS)
    for t in target.TARGETS.values():
        assert re.search(rf"^ARM_FLAGS_{t.name} = (.*)$", text, re.M).group(1).split() == list(t.flags)


@pytest.mark.parametrize("cpu", sorted(target.TARGETS))
@pytest.mark.parametrize("prec", ["double", "single"])
def test_arm_build_is_warning_free(trees, tmp_path, cpu, prec):
    """``make arm`` with -Werror and the strict flags: no warning at all, and the
    controller objects hold no mutable data (.data and .bss empty)."""
    build = target.cross_build(trees[prec], tmp_path, cpu)
    assert "warning" not in build.output.lower(), build.output
    assert build.elf.is_file()
    for name, (text, data, bss) in build.sizes.items():
        assert text > 0 and data == 0 and bss == 0, (name, text, data, bss)


def test_unknown_arm_cpu_is_refused(trees, tmp_path):
    proc = subprocess.run(["make", "-s", "-C", str(trees["single"]), "arm", f"O={tmp_path}", "ARM_CPU=cortex-m3"],
                          capture_output=True, text=True)
    assert proc.returncode != 0 and "ARM_CPU=cortex-m3: expected" in proc.stderr


PROBE = """
    .syntax unified
    .thumb
    .text
    .global probe_nops
    .type probe_nops, %function
    .thumb_func
probe_nops:
    nop
    nop
    nop
    nop
    nop
    nop
    nop
    nop
    nop
    nop
    add.w r0, r0, #1
    add.w r0, r0, #1
    bx lr
    .global probe_stack
    .type probe_stack, %function
    .thumb_func
probe_stack:
    sub sp, sp, #256
    str r0, [sp]
    add sp, sp, #256
    bx lr
"""


def test_emulator_counts_instructions_and_paints_the_stack(trees, tmp_path):
    """The harness itself, on functions whose cost is known: 10 16-bit nops, two
    32-bit adds and a return are 13 instructions; a 256-byte frame is 256 bytes."""
    arm = trees["single"] / "arm"
    (tmp_path / "probe.s").write_text(PROBE)
    (tmp_path / "main.c").write_text("int main(void);\nint main(void) { return 0; }\n")
    elf = tmp_path / "probe.elf"
    cmd = [target.CC, *target.TARGETS["cortex-m4f"].flags, "-nostartfiles", "-T", str(arm / "cortex_m.ld"),
           str(arm / "startup.c"), str(tmp_path / "main.c"), str(tmp_path / "probe.s"), "-o", str(elf)]
    subprocess.run(cmd, check=True, capture_output=True)
    emu = target.Emulator(elf, "cortex-m4f")
    assert emu.call("probe_nops", 5) == (7, 13)
    emu.paint_stack()
    assert emu.call("probe_stack", 0x12345678)[1] == 4
    assert emu.stack_used() == 256


def test_arm_single_matches_x86(trees, tmp_path, circle):
    """The M4F build replaying the circle's recorded inputs returns the x86 build's
    commands within 1e-4 u_max. Not bit for bit: both are IEEE single arithmetic
    (and -std=c99 contracts nothing into FMAs), but newlib's sinf/cosf and glibc's
    differ in the last bit for some arguments, and the observer (poles at 0.85 to
    0.96 per sample) carries such a bit for tens of samples. Until the heading starts
    to turn (t = 10 s) the angles are tiny, both libms are exact, and so is the match."""
    build = target.cross_build(trees["single"], tmp_path, "cortex-m4f")
    emu = target.Emulator(build.elf, "cortex-m4f")
    m = target.measure_pofc(emu, circle.q, circle.q_d, "single", NX)
    diff = np.max(np.abs(m.outputs - circle.u), axis=1)
    assert float(np.max(diff)) <= 1e-4 * load_controller().u_max
    assert np.all(diff[:500] == 0.0)
    assert np.any(np.abs(circle.u) >= load_controller().u_max)  # the saturated start is in the sequence


def test_soft_float_m0plus_matches_x86(trees, tmp_path, circle):
    build = target.cross_build(trees["single"], tmp_path, "cortex-m0plus")
    emu = target.Emulator(build.elf, "cortex-m0plus")
    m = target.measure_pofc(emu, circle.q[:300], circle.q_d[:300], "single", NX)
    assert np.array_equal(m.outputs, circle.u[:300])


def test_theta_reduction_keeps_the_step_cheap(trees, tmp_path):
    """Theta is reduced before sinf/cosf: a step 160 or 16,000 turns on costs what
    the same step within the first turn does (newlib's own large-argument reduction,
    above about 201 rad, would add thousands of instructions)."""
    build = target.cross_build(trees["single"], tmp_path, "cortex-m4f")
    emu = target.Emulator(build.elf, "cortex-m4f")
    counts = {}
    for turns in (0, 160, 16000):
        q = np.array([[0.1, -0.2, 0.3 + 2 * np.pi * turns]])
        counts[turns] = int(target.measure_pofc(emu, q, q + 0.01, "single", NX).instructions[0])
    assert max(counts.values()) <= 1.02 * counts[0], counts


def test_single_pofc_on_m4f_meets_the_targets(trees, tmp_path, circle):
    """Issue 12's targets for the single-precision POFC step on the Cortex-M4F, over the
    circle's 3000 samples (benchmarks/bench_arm.py takes the worst over an hour): at most
    1000 instructions, 3 KB of .text and 512 bytes of stack, and within 1.5x of the
    plain CasADi kernel of the same law, measured in the same image."""
    robot, controller = load_robot(), load_controller()
    base = target.baseline_object(pofc_step(derive(robot), robot, controller, name="casadi_pofc", precision="single"), "single",
                                  "cortex-m4f", tmp_path / "base")
    build = target.cross_build(trees["single"], tmp_path, "cortex-m4f", (base,))
    emu = target.Emulator(build.elf, "cortex-m4f")
    api = target.measure_pofc(emu, circle.q, circle.q_d, "single", NX)
    bare = target.measure_kernel(emu, "casadi_pofc", [None, circle.q, circle.q_d], 3, "single", state=(0, 1, NX))
    assert np.array_equal(bare.outputs, api.outputs)  # the same law, the same arithmetic
    assert api.instructions.max() <= 1000
    assert build.sizes["omr_pofc.o"][0] <= 3 * 1024
    assert api.stack <= 512
    assert api.instructions.max() <= 1.5 * bare.instructions.max()


# --------------------------------------------------------------------------- #
# Robots with more than three wheels, and the firmware on an emulated board
# --------------------------------------------------------------------------- #

EXAMPLES = ("ssl", "mecanum")


@pytest.fixture(scope="module")
def example_trees(tmp_path_factory):
    """Single-precision trees of the example robots (four wheels each)."""
    from importlib import resources

    from omr_codegen.spec import EXAMPLE_ROBOTS

    out = {}
    for name in EXAMPLES:
        root = tmp_path_factory.mktemp(f"arm-{name}")
        robot = load_robot(resources.files("omr_codegen.data").joinpath(EXAMPLE_ROBOTS[name]))
        generate_for(robot, None, root / "gen", precision="single")  # the gains designed for it, as `generate`
        out[name] = root / "gen" / "controller"
    return out


@pytest.mark.parametrize("name", EXAMPLES)
def test_firmware_of_a_four_wheel_robot_builds_warning_free(example_trees, tmp_path, name):
    """main_systick.c holds one voltage per motor: with room for three, gcc refused the
    four-wheel robots' firmware (-Werror=stringop-overflow: omr_pofc_step writes
    OMR_POFC_NU voltages), and without -Werror it overflowed the stack."""
    assert "#define OMR_POFC_NU 4" in (example_trees[name] / "omr_pofc.h").read_text()
    build = target.cross_build(example_trees[name], tmp_path, "cortex-m4f")
    assert "warning" not in build.output.lower(), build.output
    assert build.elf.is_file()


_qemu_missing = target.qemu_missing()
needs_qemu = pytest.mark.skipif(_qemu_missing is not None, reason=f"make arm-qemu: {_qemu_missing}")


def _x86_run(tree: Path, out: Path) -> np.ndarray:
    """``make run`` of the same single-precision tree on the host: the x86 reference."""
    proc = subprocess.run(["make", "-s", "-C", str(tree), "run", f"O={out}"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return np.genfromtxt(proc.stdout.splitlines(), delimiter=",", names=True)


def _elf_facts(elf: Path) -> tuple[dict[str, int], tuple[int, int]]:
    """The image's symbols and the first two words of its .isr_vector section (the
    initial stack pointer and the reset vector), with that section's address."""
    from elftools.elf.elffile import ELFFile

    with open(elf, "rb") as f:
        image = ELFFile(f)
        symbols = {s.name: s["st_value"] for s in image.get_section_by_name(".symtab").iter_symbols() if s.name}
        vectors = image.get_section_by_name(".isr_vector")
        sp0, reset = np.frombuffer(vectors.data()[:8], dtype="<u4")
        symbols[".isr_vector"] = vectors["sh_addr"]
    return symbols, (int(sp0), int(reset))


@needs_qemu
@pytest.mark.parametrize("name", ["paper", *EXAMPLES])
def test_firmware_runs_on_the_emulated_board_like_the_x86_build(trees, example_trees, tmp_path, name):
    """``make arm-qemu``: the bare-metal SysTick example on QEMU's netduinoplus2
    (STM32F405, Cortex-M4F at 168 MHz) steps POFC through the tree's recorded
    trajectory (example_input.csv, 10 s: 1001 samples). It boots from its own vector table
    (VTOR 0, where the board aliases flash at 0x08000000: the stack pointer and reset
    vector the core took are the image's, and .data was copied by its reset handler);
    SysTick fires every T_s of emulated time (reload = 168 MHz x T_s; by TIM2, every
    sample begins T_s after the one before to 5 us, the jitter of the instructions between
    the tick and the hook and of TIM2's 1 us count, and on average over the 1000 periods
    to 1e-6 T_s); and the voltages it printed over
    semihosting equal ``make run`` of the x86 single-precision build within 1e-4 u_max."""
    tree = trees["single"] if name == "paper" else example_trees[name]
    controller = load_controller()
    run = target.run_on_board(tree, tmp_path / "board", tree / "example_input.csv")
    x86 = _x86_run(tree, tmp_path / "x86")

    symbols, (sp0, reset) = _elf_facts(run.elf)
    assert symbols[".isr_vector"] == 0x08000000 and "_start" not in symbols  # our startup.c, not rdimon's crt0
    assert run.boot["vtor"] == 0 and (run.boot["sp0"], run.boot["reset"]) == (sp0, reset)
    assert sp0 == symbols["_estack"] and reset == symbols["Reset_Handler"] | 1
    assert run.boot["data"] == 0x0DA7A0C5

    assert run.boot["core_hz"] == target.QEMU_CORE_HZ
    assert run.boot["systick_reload"] == round(target.QEMU_CORE_HZ * controller.T_s)
    began = run.samples[:, run.columns.index("t_board_us")]
    assert len(began) == len(x86) >= 1000
    periods = np.diff(began)  # microseconds of emulated time, by TIM2
    assert np.all(np.abs(periods - 1e6 * controller.T_s) <= 5.0), np.unique(periods)  # none lost or doubled
    assert abs(np.mean(periods) - 1e6 * controller.T_s) <= 1e-6 * 1e6 * controller.T_s, np.mean(periods)

    motors = [c for c in run.columns if c.startswith("u")]
    assert len(motors) == (3 if name == "paper" else 4)
    board = run.samples[:, [run.columns.index(c) for c in motors]]
    host = np.stack([x86[c] for c in motors], axis=1)
    assert np.array_equal(run.samples[:, 0], x86["t"])
    assert np.all(run.samples[:, run.columns.index("status")] == x86["status"])
    assert np.max(np.abs(board - host)) <= 1e-4 * controller.u_max
    assert np.max(np.abs(host)) > 1.0, "the commands must not be trivially small"
