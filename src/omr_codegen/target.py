"""Cortex-M targets: cross builds of the generated controllers, and their cost on the
target measured in an emulator.

- :func:`cross_build` runs the generated Makefile's ``make arm`` for one
  :data:`TARGETS` entry (Debian's ``gcc-arm-none-eabi`` and ``libnewlib-arm-none-eabi``)
  and returns the firmware image, the controller objects and their sizes.
- :func:`baseline_object` compiles a plain CasADi export of the same law (CasADi's
  own C file, no input checks, no API; in single precision its literals and math
  calls switched to float the same way) with the same flags, as the baseline.
- :class:`Emulator` loads the image into Unicorn (a CPU emulator from PyPI; with
  pyelftools for the ELF), calls a function with the AAPCS, counts the instructions
  it executes and measures its stack by painting. Instruction counts are a lower
  bound on cycles: no wait states, no pipeline or FPU latencies, no interrupts.
- :func:`run_on_board` runs the generated Makefile's ``make arm-qemu``: the whole
  bare-metal SysTick example, booted from its own vector table on QEMU's netduinoplus2
  board (Debian's ``qemu-system-arm``), stepping POFC through a recorded trajectory;
  it returns what the firmware printed over semihosting (:class:`BoardRun`).

Unicorn and pyelftools are the ``test`` extra of the package; this module imports
them only when an :class:`Emulator` is made.
"""

from __future__ import annotations

import shutil
import struct
import subprocess
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from omr_codegen import precision as precisions
from omr_codegen.errors import BuildError

__all__ = ["TARGETS", "Target", "ArmBuild", "BoardRun", "Emulator", "toolchain_missing", "qemu_missing",
           "cross_build", "baseline_object", "object_sizes", "run_on_board"]


@dataclass(frozen=True)
class Target:
    """A Cortex-M class: its ``ARM_CPU`` name in the generated Makefile, the gcc flags
    that Makefile uses, and Unicorn's CPU model for it."""

    name: str
    flags: tuple[str, ...]
    unicorn_cpu: str
    fpu: bool
    description: str


TARGETS = {
    "cortex-m4f": Target("cortex-m4f", ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
                         "UC_CPU_ARM_CORTEX_M4", True, "Cortex-M4F, single-precision FPU"),
    "cortex-m7": Target("cortex-m7", ("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"),
                        "UC_CPU_ARM_CORTEX_M7", True, "Cortex-M7, double-precision FPU"),
    "cortex-m0plus": Target("cortex-m0plus", ("-mcpu=cortex-m0plus", "-mthumb", "-mfloat-abi=soft"),
                            "UC_CPU_ARM_CORTEX_M0", False, "Cortex-M0+, no FPU (soft float)"),
}

#: The flags of the generated Makefile's ARM_CFLAGS (kept equal by tests/test_arm.py).
ARM_CFLAGS = ("-std=c99", "-Os", "-ffunction-sections", "-fdata-sections", "-Wall", "-Wextra", "-Wpedantic",
              "-Werror", "-Wdouble-promotion", "-Wfloat-conversion")

CC, SIZE = "arm-none-eabi-gcc", "arm-none-eabi-size"

#: The emulator and board ``make arm-qemu`` uses, and the core clock its board model runs.
QEMU, QEMU_BOARD, QEMU_CORE_HZ = "qemu-system-arm", "netduinoplus2", 168_000_000


def toolchain_missing() -> str | None:
    """Why the cross builds cannot run here (None when they can)."""
    for tool in (CC, SIZE, "make"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    probe = subprocess.run([CC, *TARGETS["cortex-m4f"].flags, "-print-file-name=libm.a"], capture_output=True,
                           text=True)
    if probe.returncode != 0 or not Path(probe.stdout.strip()).is_file():
        return "newlib for arm-none-eabi is not installed (Debian: apt-get install libnewlib-arm-none-eabi)"
    return None


def qemu_missing() -> str | None:
    """Why ``make arm-qemu`` cannot run here (None when it can): the cross toolchain,
    newlib's semihosting library (rdimon) and QEMU with the netduinoplus2 board."""
    missing = toolchain_missing()
    if missing:
        return missing
    if shutil.which(QEMU) is None:
        return f"{QEMU} is not installed (Debian: apt-get install qemu-system-arm)"
    probe = subprocess.run([CC, *TARGETS["cortex-m4f"].flags, "-print-file-name=librdimon.a"], capture_output=True,
                           text=True)
    if probe.returncode != 0 or not Path(probe.stdout.strip()).is_file():
        return "newlib's semihosting library (librdimon) for arm-none-eabi is not installed"
    boards = subprocess.run([QEMU, "-M", "help"], capture_output=True, text=True).stdout
    if not any(line.split()[:1] == [QEMU_BOARD] for line in boards.splitlines()):
        return f"this {QEMU} has no {QEMU_BOARD} board"
    return None


def object_sizes(paths: list[Path]) -> dict[str, tuple[int, int, int]]:
    """``{file name: (.text, .data, .bss)}`` in bytes, as ``arm-none-eabi-size`` counts
    them (``.text`` includes read-only data)."""
    proc = subprocess.run([SIZE, *map(str, paths)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError(SIZE, ", ".join(map(str, paths)), proc.stderr.strip())
    out = {}
    for line in proc.stdout.splitlines()[1:]:
        text, data, bss, _dec, _hex, name = line.split(None, 5)
        out[Path(name).name] = (int(text), int(data), int(bss))
    return out


@dataclass(frozen=True)
class ArmBuild:
    """What :func:`cross_build` produced: the linked image, the controller objects,
    their sizes and everything the compiler printed (empty for a clean build)."""

    target: Target
    elf: Path
    objects: dict[str, Path]
    sizes: dict[str, tuple[int, int, int]]
    output: str


def cross_build(controller_dir: Path, out: Path, target: str, extra_objects: tuple[Path, ...] = ()) -> ArmBuild:
    """``make arm ARM_CPU=target`` in the generated ``controller_dir``, into ``out``.

    The image keeps ``omr_rac_step`` (the example calls only POFC) and links
    ``extra_objects`` (the baselines, each defining the function its file is named
    after), so one image serves every measurement.
    Raises :class:`BuildError` with the compiler's first error.
    """
    t = TARGETS[target]
    keep = ["omr_rac_init", "omr_rac_step", *(p.stem for p in extra_objects)]  # each baseline's function is named like its file
    libs = " ".join([*map(str, extra_objects), *(f"-Wl,--undefined={name}" for name in keep), "-lm"])
    cmd = ["make", "-C", str(controller_dir), "arm", f"O={out}", f"ARM_CPU={t.name}", f"ARM_LDLIBS={libs}"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError.from_output("make arm", str(controller_dir), proc.stderr, proc.returncode)
    root = out / "arm" / t.name
    objects = {name: root / f"{name}.o" for name in ("omr_pofc", "omr_rac")}
    return ArmBuild(t, root / "omr_firmware.elf", objects, object_sizes(list(objects.values())), proc.stderr)


@dataclass(frozen=True)
class BoardRun:
    """What the firmware printed on the emulated board (:func:`run_on_board`).

    ``boot`` holds the "# boot" line's fields as integers (``vtor``, ``sp0``, ``reset``:
    the vector table the core took its stack and reset vector from; ``data``: the
    .data check word; ``systick_reload``: core clocks per sample; ``core_hz``);
    ``samples`` one row per sample: t, u1 .. uN, status and the emulated time the
    sample began (microseconds since the first). ``elf`` is the image that ran.
    """

    elf: Path
    boot: dict[str, int]
    columns: tuple[str, ...]
    samples: np.ndarray
    output: str


def run_on_board(controller_dir: Path, out: Path, trajectory: Path, timeout: float = 600.0) -> BoardRun:
    """``make arm-qemu`` in the generated ``controller_dir`` (objects into ``out``): the
    firmware runs POFC through ``trajectory`` (the example program's CSV) on QEMU's
    netduinoplus2 board. Raises :class:`BuildError` if the build or the run fails, or
    the firmware stopped before the end of the file."""
    cmd = ["make", "-s", "-C", str(controller_dir), "arm-qemu", f"O={out.resolve()}",
           f"ARM_QEMU_INPUT={trajectory.resolve()}"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        raise BuildError("make arm-qemu", str(controller_dir), f"a run that ends within {timeout:g} s") from None
    lines = proc.stdout.splitlines()
    if proc.returncode != 0 or not lines or not lines[-1].startswith("# end:"):
        raise BuildError.from_output("make arm-qemu", str(controller_dir), proc.stderr + proc.stdout,
                                     proc.returncode or 1)
    boot = {k: int(v, 0) for k, v in (f.split("=") for f in lines[0].split()[2:])}
    header = next(line for line in lines if line.startswith("t,"))
    rows = [[float(x) for x in line.split(",")] for line in lines if line[:1].isdigit() or line[:1] == "-"]
    return BoardRun(out / "arm" / QEMU_BOARD / "omr_firmware.elf", boot, tuple(header.split(",")),
                    np.array(rows), proc.stdout)


def baseline_source(fn: ca.Function, precision: str) -> str:
    """CasADi's own C export of ``fn`` (``with_export`` off, ``casadi_int = int``), in
    single precision with its literals and math calls switched to float."""
    prec = precisions.get(precision)
    gen = ca.CodeGenerator(f"{fn.name()}.c", {"casadi_int": "int", "with_export": False, "verbose": False,
                                              "casadi_real": prec.c_type})
    gen.add(fn)
    text = gen.dump()
    return precisions.single_precision_c(text, fn.name()) if prec is precisions.SINGLE else text


def baseline_object(fn: ca.Function, precision: str, target: str, work: Path) -> Path:
    """Compile :func:`baseline_source` for ``target`` with the Makefile's flags (less
    ``-Wunused-parameter``: CasADi's calling convention passes work arrays it does not
    use). Returns the object."""
    work.mkdir(parents=True, exist_ok=True)
    src, obj = work / f"{fn.name()}.c", work / f"{fn.name()}.o"
    src.write_text(baseline_source(fn, precision))
    cmd = [CC, *TARGETS[target].flags, *ARM_CFLAGS, "-Wno-unused-parameter", "-c", str(src), "-o", str(obj)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise BuildError.from_output(CC, str(src), proc.stderr, proc.returncode)
    return obj


class Emulator:
    """An image from :func:`cross_build` in Unicorn, ready to call its functions.

    Memory: the image's flash and RAM as its linker script maps them (the load
    segments written at their run addresses, so .data is initialised as the reset
    handler would), a scratch area for arguments at :attr:`SCRATCH`, and a return
    address that ends each call. The FPU is enabled (CPACR) where the target has one.
    """

    SCRATCH = 0x30000000
    SCRATCH_SIZE = 0x10000
    _RETURN = 0x0FFF0000
    _PAINT = 0xA5A5A5A5

    def __init__(self, elf: Path, target: str):
        from elftools.elf.elffile import ELFFile
        import unicorn
        import unicorn.arm_const as arm

        self.target = TARGETS[target]
        self._arm = arm
        with open(elf, "rb") as f:
            image = ELFFile(f)
            self.symbols = {s.name: s["st_value"] for s in image.get_section_by_name(".symtab").iter_symbols()
                            if s.name}
            segments = [(s["p_vaddr"], s["p_paddr"], s.data(), s["p_memsz"]) for s in image.iter_segments()
                        if s["p_type"] == "PT_LOAD"]
        uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
        uc.ctl_set_cpu_model(getattr(unicorn.arm_const, self.target.unicorn_cpu))
        uc.mem_map(0x08000000, 0x40000, unicorn.UC_PROT_READ | unicorn.UC_PROT_EXEC)
        uc.mem_map(0x20000000, 0x8000, unicorn.UC_PROT_READ | unicorn.UC_PROT_WRITE)
        uc.mem_map(self.SCRATCH, self.SCRATCH_SIZE, unicorn.UC_PROT_READ | unicorn.UC_PROT_WRITE)
        uc.mem_map(self._RETURN, 0x1000, unicorn.UC_PROT_ALL)
        uc.mem_write(self._RETURN, b"\x00\xbf" * 8)  # nop: emulation stops on reaching it
        for vaddr, paddr, data, _size in segments:
            uc.mem_write(vaddr, data)
            if paddr != vaddr:
                uc.mem_write(paddr, data)
        if self.target.fpu:
            uc.reg_write(arm.UC_ARM_REG_C1_C0_2, 0xF << 20)
        self.uc = uc
        self.stack_top = self.symbols["_estack"]
        self.stack_bottom = self.symbols["_ebss"]
        self._count = 0
        self._entry_sp = self.stack_top
        self._sizes: dict[tuple[int, int], int] = {}
        uc.hook_add(unicorn.UC_HOOK_BLOCK, self._block)

    def _block(self, uc, address: int, size: int, _data) -> None:
        n = self._sizes.get((address, size))
        if n is None:  # Thumb-2: a halfword 0b11101/0b11110/0b11111 opens a 32-bit instruction
            code, i, n = bytes(uc.mem_read(address, size)), 0, 0
            while i < size:
                i += 4 if (code[i + 1] >> 3) in (0x1D, 0x1E, 0x1F) else 2
                n += 1
            self._sizes[(address, size)] = n
        self._count += n

    def paint_stack(self) -> None:
        """Fill the free stack (from the end of .bss to the top) with the paint word."""
        n = (self.stack_top - self.stack_bottom) // 4
        self.uc.mem_write(self.stack_bottom, struct.pack("<I", self._PAINT) * n)

    def stack_used(self) -> int:
        """Bytes of stack written since :meth:`paint_stack` below the stack pointer the
        last :meth:`call` started with (arguments passed on the stack are the caller's)."""
        data = bytes(self.uc.mem_read(self.stack_bottom, self.stack_top - self.stack_bottom))
        paint = struct.pack("<I", self._PAINT)
        for i in range(0, len(data), 4):
            if data[i:i + 4] != paint:
                return max(0, self._entry_sp - (self.stack_bottom + i))
        return 0

    def call(self, name: str, *args: int) -> tuple[int, int]:
        """Call ``name(args...)`` (integers or pointers, AAPCS: r0-r3, then the stack)
        with the stack pointer at the top of the stack. Returns ``(r0, instructions)``."""
        arm = self._arm
        regs = (arm.UC_ARM_REG_R0, arm.UC_ARM_REG_R1, arm.UC_ARM_REG_R2, arm.UC_ARM_REG_R3)
        spill = args[4:]
        sp = self.stack_top - 4 * len(spill) - (4 * len(spill)) % 8
        if spill:
            self.uc.mem_write(sp, struct.pack(f"<{len(spill)}I", *spill))
        for reg, value in zip(regs, args[:4]):
            self.uc.reg_write(reg, value)
        self.uc.reg_write(arm.UC_ARM_REG_SP, sp)
        self._entry_sp = sp
        self.uc.reg_write(arm.UC_ARM_REG_LR, self._RETURN | 1)
        self._count = 0
        self.uc.emu_start(self.symbols[name] | 1, self._RETURN)
        return self.uc.reg_read(arm.UC_ARM_REG_R0), self._count

    def write(self, address: int, fmt: str, values) -> None:
        self.uc.mem_write(address, struct.pack(fmt, *values))

    def read(self, address: int, fmt: str) -> tuple:
        return struct.unpack(fmt, bytes(self.uc.mem_read(address, struct.calcsize(fmt))))


@dataclass(frozen=True)
class Measurement:
    """One function run over an input sequence in the :class:`Emulator`: its outputs
    per step, the instructions each step executed and the deepest stack of any step."""

    outputs: np.ndarray
    instructions: np.ndarray
    stack: int


def _layout(emu: Emulator, precision: str, vectors: int):
    """Scratch addresses for ``vectors`` 3-vectors of omr_real, and their struct format."""
    prec = precisions.get(precision)
    size = 4 if prec is precisions.SINGLE else 8
    fmt = "<3f" if size == 4 else "<3d"
    return [emu.SCRATCH + 0x1000 + 0x40 * i for i in range(vectors)], fmt, size


def measure_pofc(emu: Emulator, q, q_d, precision: str, nx: int) -> Measurement:
    """``omr_pofc_step`` over the rows of ``q``, ``q_d`` from the initial state: the
    commands ``u`` (float64), instructions per step, worst stack. Raises if a step
    does not return OMR_OK."""

    (pq, pqd, pu), fmt, size = _layout(emu, precision, 3)
    state = emu.SCRATCH
    emu.write(state, f"<{(nx + 3) * size}x", [])
    emu.call("omr_pofc_init", state)
    emu.paint_stack()
    out, counts = np.empty((len(q), 3)), np.empty(len(q), dtype=np.int64)
    for k in range(len(q)):
        emu.write(pq, fmt, q[k])
        emu.write(pqd, fmt, q_d[k])
        status, counts[k] = emu.call("omr_pofc_step", state, pq, pqd, pu)
        if status != 0:
            raise BuildError("emulator", "omr_pofc_step", f"status {status} at step {k}")
        out[k] = emu.read(pu, fmt)
    return Measurement(out, counts, emu.stack_used())


def measure_rac(emu: Emulator, q, dq, q_d, dq_d, ddq_d, precision: str) -> Measurement:
    """``omr_rac_step`` over the rows of its five inputs (see :func:`measure_pofc`)."""

    ptrs, fmt, _ = _layout(emu, precision, 6)
    state = emu.SCRATCH
    emu.call("omr_rac_init", state)
    emu.paint_stack()
    out, counts = np.empty((len(q), 3)), np.empty(len(q), dtype=np.int64)
    for k in range(len(q)):
        for p, v in zip(ptrs, (q[k], dq[k], q_d[k], dq_d[k], ddq_d[k])):
            emu.write(p, fmt, v)
        status, counts[k] = emu.call("omr_rac_step", state, *ptrs)
        if status != 0:
            raise BuildError("emulator", "omr_rac_step", f"status {status} at step {k}")
        out[k] = emu.read(ptrs[5], fmt)
    return Measurement(out, counts, emu.stack_used())


def measure_kernel(emu: Emulator, name: str, inputs: list, n_out: int, precision: str,
                   state: tuple[int, int, int] | None = None) -> Measurement:
    """A plain CasADi export ``name(arg, res, iw, w, mem)`` over a sequence: ``inputs``
    lists, per argument, an array of 3-vector rows, or None for the state argument;
    ``state = (argument index, result index, length)`` starts that argument at zero and
    feeds that result back into it between steps (the copy is the harness's, not
    counted). The first result (3 values) is returned per step."""

    prec = precisions.get(precision)
    size = 4 if prec is precisions.SINGLE else 8
    ch = "f" if size == 4 else "d"
    base = emu.SCRATCH + 0x2000
    arg_ptrs = [base + 0x100 * i for i in range(len(inputs))]
    res_ptrs = [base + 0x800 + 0x100 * i for i in range(n_out)]
    arg, res, work = base + 0xE00, base + 0xE40, base + 0x1000
    emu.write(arg, f"<{len(arg_ptrs)}I", arg_ptrs)
    emu.write(res, f"<{len(res_ptrs)}I", res_ptrs)
    steps = next(len(v) for v in inputs if v is not None)
    if state is not None:
        nx = state[2]
        emu.write(arg_ptrs[state[0]], f"<{nx}{ch}", [0.0] * nx)
    emu.paint_stack()
    out, counts = np.empty((steps, 3)), np.empty(steps, dtype=np.int64)
    for k in range(steps):
        for i, rows in enumerate(inputs):
            if rows is not None:
                emu.write(arg_ptrs[i], f"<3{ch}", rows[k])
        status, counts[k] = emu.call(name, arg, res, work, work + 0x400, 0)
        if status != 0:
            raise BuildError("emulator", name, f"status {status} at step {k}")
        out[k] = emu.read(res_ptrs[0], f"<3{ch}")
        if state is not None:
            emu.write(arg_ptrs[state[0]], f"<{nx}{ch}", emu.read(res_ptrs[state[1]], f"<{nx}{ch}"))
    return Measurement(out, counts, emu.stack_used())
