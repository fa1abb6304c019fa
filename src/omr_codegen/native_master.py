"""The native co-simulation master: C (``csrc/omr_master.c``) that loads the FMU binaries
through the FMI 2.0 C API (dlopen / LoadLibrary) and runs :func:`omr_codegen.cosim.closed_loop`'s
schedule in one call, instead of FMPy's ctypes calls from Python, sample by sample.

The C is compiled once per process with the C compiler the FMUs are built with
(``OMR_CC``, default gcc) and loaded through ctypes; :func:`compile_master` also builds it
as a program (``omr_master RUN_FILE RECORD_FILE``) for linux64 or, with mingw-w64, for
win64, to run the same loop on the Windows binaries under wine (:func:`run_program`).

Every number that reaches the FMUs is computed as the FMPy master computes it (the
sample times, RAC's differenced velocity, the odometry and the vision frames of
:mod:`omr_codegen.sensing`, the noise drawn by NumPy beforehand), so the two masters
give the same trajectories bit for bit; the tests check it on every example robot.
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess
import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from omr_codegen.errors import BuildError
from omr_codegen.fsutil import make_scratch

__all__ = ["SOURCE", "NativeSlave", "LoopArrays", "NativeFailure", "compile_master", "master_library", "run",
           "replay", "find_wine", "run_program", "write_run_file", "read_record"]

#: The master's C sources (shipped in the package).
SOURCE = Path(__file__).resolve().parent / "csrc"

#: The FMI platforms the master is built for, with the compiler each needs.
COMPILERS = {"linux64": "gcc", "win64": "x86_64-w64-mingw32-gcc"}

#: How the master is compiled: ISO C99, -O2 and nothing that changes a result (no
#: -fno-math-errno here: the odometry's sin and cos stay the two libm calls Python makes).
MASTER_CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]


def _fmi_headers() -> Path:
    from omr_codegen.fmu.compiler import FMI_HEADERS

    return FMI_HEADERS


def compile_master(out: Path, platform: str = "linux64", kind: str = "library",
                   compiler: str | None = None) -> Path:
    """Compile the master into ``out`` (a directory) for ``platform`` (``linux64`` or
    ``win64``) as a shared ``library`` (ctypes) or a ``program``; returns its path.
    ``compiler`` defaults to ``OMR_CC`` or gcc (linux64), x86_64-w64-mingw32-gcc (win64).
    Raises :class:`BuildError` when the compiler is missing or fails."""
    if platform not in COMPILERS:
        raise ValueError(f"platform: {platform!r}, expected one of {sorted(COMPILERS)}")
    if kind not in ("library", "program"):
        raise ValueError(f"kind: {kind!r}, expected 'library' or 'program'")
    compiler = compiler or (os.environ.get("OMR_CC", "gcc") if platform == "linux64" else COMPILERS[platform])
    out.mkdir(parents=True, exist_ok=True)
    suffix = {("linux64", "library"): ".so", ("linux64", "program"): "",
              ("win64", "library"): ".dll", ("win64", "program"): ".exe"}[platform, kind]
    target = out / (("libomr_master" if kind == "library" and platform == "linux64" else "omr_master") + suffix)
    cmd = [compiler, *MASTER_CFLAGS, f"-I{SOURCE}", f"-I{_fmi_headers()}", "-o", str(target), str(SOURCE / "omr_master.c")]
    if kind == "library":
        cmd[1:1] = ["-shared", "-fPIC", "-fvisibility=hidden"] if platform == "linux64" else ["-shared"]
    else:
        cmd.insert(1, "-DOMR_MASTER_PROGRAM")
    if platform == "linux64":
        cmd += ["-ldl", "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        raise BuildError(compiler, "the native master (omr_master.c)",
                         f"a C compiler to run ({exc.strerror}; set OMR_CC, or pass --master fmpy)") from None
    if proc.returncode != 0:
        raise BuildError.from_output(compiler, "the native master (omr_master.c)", proc.stderr, proc.returncode)
    return target


# --------------------------------------------------------------------------- #
# The library, through ctypes
# --------------------------------------------------------------------------- #


class _Sensing(ctypes.Structure):
    _fields_ = [("kind", ctypes.c_int), ("counts", ctypes.c_long), ("delay", ctypes.c_long),
                ("noise", ctypes.c_double), ("noise_draws", ctypes.c_void_p), ("pinv", ctypes.c_void_p),
                ("nu", ctypes.c_size_t), ("rate", ctypes.c_double), ("latency", ctypes.c_double),
                ("noise_xy", ctypes.c_double), ("noise_theta", ctypes.c_double), ("frame_draws", ctypes.c_void_p),
                ("frames", ctypes.c_long), ("true_pose", ctypes.c_void_p), ("odometry", ctypes.c_void_p),
                ("last_counts", ctypes.c_void_p), ("held", ctypes.c_void_p), ("frame", ctypes.c_long),
                ("seen", ctypes.c_long)]


class _Loop(ctypes.Structure):
    _fields_ = [("n", ctypes.c_long), ("T_s", ctypes.c_double),
                ("n_params", ctypes.c_size_t), ("param_vr", ctypes.c_void_p), ("param_value", ctypes.c_void_p),
                ("y_n", ctypes.c_size_t), ("y_vr", ctypes.c_void_p), ("d_n", ctypes.c_size_t),
                ("d_vr", ctypes.c_void_p), ("u_n", ctypes.c_size_t), ("u_vr", ctypes.c_void_p),
                ("i_n", ctypes.c_size_t), ("i_vr", ctypes.c_void_p), ("o_n", ctypes.c_size_t),
                ("o_vr", ctypes.c_void_p), ("differenced", ctypes.c_int), ("vel_at", ctypes.c_size_t),
                ("reset_plant", ctypes.c_int), ("reset_controller", ctypes.c_int), ("y", ctypes.c_void_p),
                ("c_in", ctypes.c_void_p), ("c_out", ctypes.c_void_p), ("sensing", ctypes.POINTER(_Sensing))]


class _Failure(ctypes.Structure):
    _fields_ = [("who", ctypes.c_int), ("time", ctypes.c_double), ("function", ctypes.c_char * 64)]


_LIBRARY: list[ctypes.CDLL] = []
_LIBRARY_LOCK = threading.Lock()


def master_library() -> ctypes.CDLL:
    """The master compiled for this process and loaded (once; the compiled file is
    removed as soon as it is loaded, so nothing is left behind). Raises
    :class:`BuildError` when it cannot be compiled."""
    with _LIBRARY_LOCK:
        if _LIBRARY:
            return _LIBRARY[0]
        from omr_codegen import cache

        work = make_scratch("master")  # marked with this PID: a later run removes it if we are killed
        try:  # a product of the cache: its key covers the package's source (omr_master.c) and the compiler
            compiler = os.environ.get("OMR_CC", "gcc")
            cache.files("native-master", {"compiler": cache.compiler_identity(compiler), "cflags": MASTER_CFLAGS},
                        Path(work), lambda: compile_master(Path(work)), ["libomr_master.so"])
            lib = ctypes.CDLL(str(Path(work) / "libomr_master.so"))
        finally:
            shutil.rmtree(work, ignore_errors=True)
        lib.omr_fmu_open.restype = ctypes.c_void_p
        lib.omr_fmu_open.argtypes = [ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_char_p, ctypes.c_int,
                                     ctypes.c_char_p, ctypes.c_size_t]
        lib.omr_fmu_close.restype = None
        lib.omr_fmu_close.argtypes = [ctypes.c_void_p]
        lib.omr_fmu_last_error.restype = ctypes.c_char_p
        lib.omr_fmu_last_error.argtypes = [ctypes.c_void_p]
        lib.omr_master_start.restype = ctypes.c_int
        lib.omr_master_start.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(_Loop),
                                         ctypes.POINTER(_Failure)]
        lib.omr_master_steps.restype = ctypes.c_int
        lib.omr_master_steps.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.POINTER(_Loop), ctypes.c_long,
                                         ctypes.c_long, ctypes.POINTER(_Failure)]
        lib.omr_master_replay.restype = ctypes.c_int
        lib.omr_master_replay.argtypes = [ctypes.c_void_p, ctypes.POINTER(_Loop), ctypes.c_void_p,
                                          ctypes.POINTER(_Failure)]
        lib.omr_master_fsum.restype = ctypes.c_double
        lib.omr_master_fsum.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        _LIBRARY.append(lib)
        return lib


def host_platform() -> str:
    """The FMI platform of this Python (``linux64``, ``win64``, ``darwin64``)."""
    import fmpy

    return fmpy.platform


class NativeSlave:
    """One FMU instance for the native master: the FMU extracted into a private temporary
    directory (removed by :meth:`close`), its binary for this platform loaded and
    instantiated by the master's C. Variables by name in :attr:`vr`, the
    modelDescription in :attr:`md`, as :class:`omr_codegen.cosim.Slave` has them.
    Raises ``RuntimeError`` (naming the FMU) when its binary cannot be loaded or
    instantiated, :class:`BuildError` when the master cannot be compiled."""

    def __init__(self, fmu: str | Path, instance_name: str | None = None, logging_on: bool = False):
        from fmpy import read_model_description

        self.path = Path(fmu)
        self._tmp = str(make_scratch("fmu"))  # marked with this PID: a later run removes it if we are killed
        self._handle: int | None = None
        try:
            with zipfile.ZipFile(self.path) as zf:
                zf.extractall(self._tmp)
            self.md = read_model_description(self._tmp)
            self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
            self.identifier = self.md.coSimulation.modelIdentifier
            self.instance_name = instance_name or self.identifier
            platform = host_platform()
            extension = {"win64": ".dll", "darwin64": ".dylib"}.get(platform, ".so")
            binary = Path(self._tmp) / "binaries" / platform / f"{self.identifier}{extension}"
            lib = master_library()
            error = ctypes.create_string_buffer(1024)
            handle = lib.omr_fmu_open(str(binary).encode(), self.md.guid.encode(), self.instance_name.encode(),
                                      (Path(self._tmp) / "resources").as_uri().encode(), int(logging_on), error,
                                      len(error))
            if not handle:
                raise RuntimeError(f"{self.path.name}: {error.value.decode('utf-8', 'replace')}")
            self._handle = handle
        except BaseException:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise

    @property
    def handle(self) -> int:
        """The master's ``omr_fmu *`` of this instance."""
        if self._handle is None:
            raise RuntimeError(f"{self.path.name}: the instance is closed")
        return self._handle

    def last_error(self) -> str:
        """The FMU's latest error (or other) log message since the last run started."""
        if self._handle is None:
            return "no log message"
        return master_library().omr_fmu_last_error(self._handle).decode("utf-8", "replace")

    def close(self) -> None:
        """Terminate and free the instance, unload its binary, remove the extracted FMU."""
        if self._handle is not None:
            handle, self._handle = self._handle, None
            master_library().omr_fmu_close(handle)
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> "NativeSlave":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # an instance a study dropped without closing
        try:
            self.close()
        except Exception:  # noqa: BLE001 - at interpreter exit the library may be gone
            pass


@dataclass
class LoopArrays:
    """One run's arrays for the master (see ``omr_loop`` in ``omr_master.h``): the
    record (``y``, ``c_in`` with the reference columns filled in, ``c_out``; one row per
    sample), the value references as ``uint32`` arrays, the plant's start values, RAC's
    differenced velocity (``vel_at``: its first input column, or None) and, for a run
    with sensing, the :class:`~omr_codegen.sensing.PoseSensor`."""

    n: int
    T_s: float
    param_vr: np.ndarray
    param_value: np.ndarray
    y_vr: np.ndarray
    d_vr: np.ndarray
    u_vr: np.ndarray
    i_vr: np.ndarray
    o_vr: np.ndarray
    y: np.ndarray
    c_in: np.ndarray
    c_out: np.ndarray
    vel_at: int | None = None
    sensor: object = None


@dataclass(frozen=True)
class NativeFailure(Exception):
    """An FMU refused a call: ``who`` (0 plant, 1 controller), the time and the function."""

    who: int
    time: float
    function: str


def _address(a: np.ndarray) -> int:
    """The address of a C-contiguous array's data (without ``a.ctypes``'s objects)."""
    assert a.flags.c_contiguous, "arrays handed to the master are C-contiguous"
    return a.__array_interface__["data"][0]


class _SensingState:
    """The sensing part of a run: the pre-drawn noise and the C work arrays (kept alive here)."""

    def __init__(self, sensor, n: int):
        from omr_codegen.sensing import Encoders

        self.sensor = sensor
        enc, vis = sensor.sensing.encoders, sensor.sensing.vision
        encoder_draws, frame_draws = sensor.draws()
        self.keep = [np.ascontiguousarray(encoder_draws, dtype=np.float64),
                     np.ascontiguousarray(frame_draws, dtype=np.float64),
                     np.ascontiguousarray(sensor.inverse_map, dtype=np.float64),
                     np.zeros((n + 1, 3)), np.zeros((n + 1, 3)), np.zeros(max(1, sensor.wheel_map.shape[0])),
                     np.zeros(3)]
        draws, frames, pinv, true_pose, odometry, last, held = self.keep
        s = self.c = _Sensing()
        s.true_pose, s.odometry, s.last_counts, s.held = map(_address, (true_pose, odometry, last, held))
        s.frame = -1
        if isinstance(enc, Encoders):
            s.kind, s.counts, s.delay, s.noise = 1, enc.counts, enc.delay, enc.noise
            s.noise_draws = _address(draws) if enc.noise > 0.0 else None
            s.pinv, s.nu = _address(pinv), pinv.shape[1]
        elif vis is not None:
            s.kind, s.rate, s.latency, s.noise_xy, s.noise_theta = 2, vis.rate, vis.latency, vis.noise_xy, vis.noise_theta
            s.frame_draws, s.frames = (_address(frames) if len(frames) else None), len(frames)


def _loop(arrays: LoopArrays, reset: tuple[bool, bool], sensing: "_SensingState | None") -> _Loop:
    loop = _Loop()
    loop.n, loop.T_s = arrays.n, arrays.T_s
    loop.n_params, loop.param_vr, loop.param_value = (len(arrays.param_vr), _address(arrays.param_vr),
                                                      _address(arrays.param_value))
    for name in ("y", "d", "u", "i", "o"):
        vr = getattr(arrays, f"{name}_vr")
        setattr(loop, f"{name}_n", len(vr))
        setattr(loop, f"{name}_vr", _address(vr))
    loop.differenced = int(arrays.vel_at is not None)
    loop.vel_at = arrays.vel_at or 0
    loop.reset_plant, loop.reset_controller = int(reset[0]), int(reset[1])
    loop.y, loop.c_in, loop.c_out = _address(arrays.y), _address(arrays.c_in), _address(arrays.c_out)
    loop.sensing = ctypes.pointer(sensing.c) if sensing is not None else None
    return loop


def run(plant: NativeSlave, controller: NativeSlave, arrays: LoopArrays, reset: tuple[bool, bool] = (False, False),
        progress: Callable[[float], None] | None = None) -> None:
    """Run the closed loop of ``arrays`` on two open instances (``reset``: each was used
    before, fmi2Reset it first), filling in ``arrays.y``, ``c_in`` and ``c_out``. The
    samples go to C in twenty pieces when ``progress`` is given (called with the
    fraction done), else in one. Raises :class:`NativeFailure` when an FMU refuses a
    call and ``ValueError`` if the master rejects the arrays."""
    lib = master_library()
    sensing = _SensingState(arrays.sensor, arrays.n) if arrays.sensor is not None else None
    loop, failure = _loop(arrays, reset, sensing), _Failure()
    status = lib.omr_master_start(plant.handle, controller.handle, ctypes.byref(loop), ctypes.byref(failure))
    pieces = [0, arrays.n + 1]
    if progress is not None:
        every = max(1, arrays.n // 20)
        pieces = [*range(0, arrays.n + 1, every), arrays.n + 1]
    for first, last in zip(pieces, pieces[1:]):
        if status != 0:
            break
        status = lib.omr_master_steps(plant.handle, controller.handle, ctypes.byref(loop), first, last,
                                      ctypes.byref(failure))
        if progress is not None and status == 0 and last <= arrays.n:
            progress(first / arrays.n)
    if status == 1:
        raise NativeFailure(failure.who, failure.time, failure.function.decode())
    if status != 0:
        raise ValueError("the native master rejected the run's arrays (a frame not drawn, or a size out of range)")


def replay(plant: NativeSlave, u: np.ndarray, T_s: float, outputs: list[str],
           parameters: dict[str, float] | None = None, reset: bool = False) -> np.ndarray:
    """The plant alone, open loop, in C: its motor inputs set to each row of ``u``
    (``n`` x motors, C order) and held over a step of ``T_s`` from t = 0, after its
    ``parameters`` are set and it is initialized (``reset``: it ran before). Returns its
    ``outputs`` before every step and after the last, (n + 1) x len(outputs). Raises
    :class:`NativeFailure` when it refuses a call."""
    u = np.ascontiguousarray(u, dtype=np.float64)
    params = dict(parameters or {})
    vr = lambda names: np.array([plant.vr[name] for name in names], dtype=np.uint32)  # noqa: E731
    motors = [v.name for v in plant.md.modelVariables if v.causality == "input"]
    if u.ndim != 2 or u.shape[1] != len(motors):
        raise ValueError(f"u: {u.shape}, expected n x {len(motors)} ({', '.join(motors)})")
    y = np.zeros((len(u) + 1, len(outputs)))
    keep = [vr(list(params)), np.array([float(v) for v in params.values()]), vr(outputs), vr(motors)]
    loop, failure = _Loop(), _Failure()
    loop.n, loop.T_s = len(u), T_s
    loop.n_params, loop.param_vr, loop.param_value = len(params), _address(keep[0]), _address(keep[1])
    loop.y_n, loop.y_vr, loop.u_n, loop.u_vr = len(outputs), _address(keep[2]), len(motors), _address(keep[3])
    loop.reset_plant, loop.y = int(reset), _address(y)
    status = master_library().omr_master_replay(plant.handle, ctypes.byref(loop), _address(u), ctypes.byref(failure))
    if status == 1:
        raise NativeFailure(failure.who, failure.time, failure.function.decode())
    if status != 0:
        raise ValueError("the native master rejected the replay's arrays")
    return y


# --------------------------------------------------------------------------- #
# The program: run files and records
# --------------------------------------------------------------------------- #


def _text(value: str) -> bytes:
    data = value.encode("utf-8")
    return np.int64(len(data)).tobytes() + data


def _counted(a: np.ndarray, dtype: str) -> bytes:
    a = np.ascontiguousarray(a, dtype=dtype).ravel()
    return np.int64(a.size).tobytes() + a.tobytes()


def write_run_file(path: Path, binaries: tuple[str, str], guids: tuple[str, str], arrays: LoopArrays) -> None:
    """Write the run file of :func:`run_program`: the two binaries (as the program will
    open them: a Windows path under wine), their GUIDs and the run's arrays (no sensing:
    the program is for comparing platforms)."""
    if arrays.sensor is not None:
        raise ValueError("the master program runs without sensing")
    parts = [b"OMRRUN01"]
    for binary, guid in zip(binaries, guids):
        parts += [_text(binary), _text(guid), _text("file:///")]
    parts += [np.int64(arrays.n).tobytes(), np.float64(arrays.T_s).tobytes(), _counted(arrays.param_vr, "<u4"),
              _counted(arrays.param_value, "<f8")]
    parts += [_counted(getattr(arrays, f"{name}_vr"), "<u4") for name in ("y", "d", "u", "i", "o")]
    parts += [np.int64(int(arrays.vel_at is not None)).tobytes(), np.int64(arrays.vel_at or 0).tobytes(),
              _counted(arrays.c_in, "<f8"), np.int64(0).tobytes()]
    path.write_bytes(b"".join(parts))


def read_record(path: Path, arrays: LoopArrays) -> None:
    """Read a record written by the program into ``arrays`` (``y``, ``c_in``, ``c_out``);
    raises :class:`NativeFailure` for a run an FMU stopped, ``ValueError`` for a file
    that is not a record of this run."""
    data = path.read_bytes()
    if data[:8] != b"OMROUT01":
        raise ValueError(f"{path}: not a record of the native master")
    at = 8

    def integer() -> int:
        nonlocal at
        at += 8
        return int(np.frombuffer(data, "<i8", 1, at - 8)[0])

    def text() -> str:
        nonlocal at
        n = integer()
        at += n
        return data[at - n:at].decode("utf-8", "replace")

    status = integer()
    failure = None
    if status == 1:
        who = integer()
        at += 8
        failure = NativeFailure(who, float(np.frombuffer(data, "<f8", 1, at - 8)[0]), text())
        text()  # the FMU's message
    for name in ("y", "c_in", "c_out"):
        n = integer()
        target = getattr(arrays, name)
        if n != target.size:
            raise ValueError(f"{path}: {name} has {n} values, expected {target.size}")
        target.ravel()[:] = np.frombuffer(data, "<f8", n, at)
        at += 8 * n
    if failure is not None:
        raise failure
    if status != 0:
        raise ValueError(f"{path}: the master rejected the run (status {status})")


def find_wine() -> str | None:
    """The wine loader for win64 programs (Debian's wine64 package), or None."""
    for name in ("wine64", "wine"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/lib/wine/wine64" if Path("/usr/lib/wine/wine64").is_file() else None


def run_program(program: Path, binaries: tuple[Path, Path], guids: tuple[str, str], arrays: LoopArrays,
                work: Path, wine: str | None = None) -> None:
    """Run the master ``program`` (:func:`compile_master` with ``kind="program"``) on two
    FMU binaries, filling in ``arrays``; ``wine`` is the wine loader for a win64 program
    (the binaries' paths are then given as wine's ``Z:`` drive). Raises
    :class:`NativeFailure` or ``RuntimeError`` (the program failed to run)."""
    def as_seen(path: Path) -> str:
        return "Z:" + str(path.resolve()).replace("/", "\\") if wine else str(path.resolve())

    run_file, record = work / "run.bin", work / "record.bin"
    write_run_file(run_file, (as_seen(binaries[0]), as_seen(binaries[1])), guids, arrays)
    cmd = [*([wine] if wine else []), str(program), as_seen(run_file), as_seen(record)]
    env = {**os.environ, "WINEDEBUG": "-all"} if wine else None
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode not in (0, 1) or not record.is_file():
        raise RuntimeError(f"{' '.join(cmd)} exited with {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    read_record(record, arrays)

