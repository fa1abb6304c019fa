"""The FMI masters: the plant FMU and a controller FMU in a closed loop, driven either by
the native master (:mod:`omr_codegen.native_master`: C through the FMI 2.0 C API, the
default, for speed) or by FMPy's low-level FMI 2.0 API from Python (the reference); the
two run the same schedule and give the same trajectories bit for bit.

The loop, per sample k at ``t_k = k T_s``::

    read the plant's outputs (pose, velocities; shaft angles for encoders) at t_k
    the pose the controller is given: the true one, or the sensing's (omr_codegen.sensing)
    set the controller's inputs for sample k; get u_k (direct feedthrough)
    step the plant over [t_k, t_k + T_s] with u_k held; step the controller

POFC receives the measured position only; RAC also receives a velocity: by default
the plant's world-frame velocity outputs (the ideal measurement, which flatters RAC,
not POFC), or with ``rac_velocity="differenced"`` the backward difference of the pose
it is given (the paper's RAC differentiated encoder positions). Every signal is
recorded at every sample (the velocities recorded are the plant's true ones).
"""

from __future__ import annotations

import ctypes
import shutil
import threading
import weakref
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
from fmpy import read_model_description
from fmpy.fmi2 import FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE, \
    fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi1 import FMICallException, calloc, free

from omr_codegen import native_master
from omr_codegen.errors import ConfigError, FmuError
from omr_codegen.fsutil import make_scratch
from omr_codegen.fmu.spec import DISTURBANCE, POFC_INPUTS, POSE, RAC_INPUTS, REFERENCE, REFERENCE_RATES, \
    VELOCITY, is_motor, shaft_names
from omr_codegen.native_master import NativeSlave
from omr_codegen.scenarios import Reference, Scenario
from omr_codegen.sensing import PoseSensor, Sensing, nominal_wheel_map

#: Most samples one co-simulation may record (its signals are held in memory:
#: 19 doubles a sample, so about 150 MB at the bound; 10,000 s at T_s = 10 ms).
MAX_SAMPLES = 1_000_000

fmi2Real = ctypes.c_double
fmi2VR = ctypes.c_uint


#: Live instances by instance name, for :func:`_dispatch_log`.
_INSTANCES: dict[str, "weakref.ref[Slave]"] = {}


def _dispatch_log(env, name, status, category, message) -> None:
    """The one logger every instance gets. FMPy's native proxy (which formats the
    variadic message) keeps a single logger for the process, the last one registered,
    so per-instance loggers would receive each other's messages; this one routes each
    message by the instance name the FMU passes back."""
    ref = _INSTANCES.get(name.decode("utf-8", "replace") if name else "")
    slave = ref() if ref is not None else None
    if slave is not None:
        slave.messages.append((int(status), message.decode("utf-8", "replace")))


_LOGGER = fmi2CallbackLoggerTYPE(_dispatch_log)


class Slave:
    """One FMU instance through FMPy's low-level API, with variables by name.

    Log messages are collected in :attr:`messages` as ``(status, text)``. The FMU is
    extracted into a private temporary directory (``omr-fmu-PID-*``,
    :func:`~omr_codegen.fsutil.make_scratch`), removed by :meth:`close`. Instance
    names are made unique in the process (a suffix ``#N`` where needed), since log
    messages are routed by them.
    """

    def __init__(self, fmu: str | Path, instance_name: str | None = None, logging_on: bool = False):
        self.path = Path(fmu)
        self._tmp = str(make_scratch("fmu"))  # marked with this PID: a later run removes it if we are killed
        with zipfile.ZipFile(self.path) as zf:
            zf.extractall(self._tmp)
        self.md = read_model_description(self._tmp)
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.identifier = self.md.coSimulation.modelIdentifier
        self.messages: list[tuple[int, str]] = []
        name = base = instance_name or self.identifier
        serial = 1
        while name in _INSTANCES and _INSTANCES[name]() is not None:
            serial += 1
            name = f"{base}#{serial}"
        self.instance_name = name
        _INSTANCES[name] = weakref.ref(self)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self._tmp, modelIdentifier=self.identifier,
                             instanceName=name)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _LOGGER
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        from fmpy.logging import addLoggerProxy

        addLoggerProxy(ctypes.byref(self._callbacks))
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        self._open = True

    def last_error(self) -> str:
        """The FMU's latest error (or other) log message, for an error line."""
        for status, text in reversed(self.messages):
            if status >= 3:
                return text
        return self.messages[-1][1] if self.messages else "no log message"

    def vrs(self, names: list[str]) -> ctypes.Array:
        return (fmi2VR * len(names))(*[self.vr[n] for n in names])

    def set(self, values: Mapping[str, float]) -> None:
        self.fmu.setReal([self.vr[n] for n in values], [float(v) for v in values.values()])

    def get(self, names: list[str]) -> list[float]:
        return self.fmu.getReal([self.vr[n] for n in names])

    def initialize(self, start_values: Mapping[str, float] | None = None, start_time: float = 0.0) -> None:
        self.fmu.setupExperiment(startTime=start_time)
        if start_values:
            self.set(start_values)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()

    def close(self) -> None:
        if self._open:
            self._open = False
            try:
                self.fmu.terminate()
            except Exception:  # noqa: BLE001 - terminating an instance in error state may fail
                pass
            self.fmu.freeInstance()
            if _INSTANCES.get(self.instance_name, lambda: None)() is self:
                del _INSTANCES[self.instance_name]
            shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> "Slave":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Port:
    """Preallocated value-reference and value arrays, for a few calls through FMPy."""

    def __init__(self, slave: Slave, names: list[str]):
        self.slave, self.n = slave, len(names)
        self.vr = slave.vrs(names)
        self.values = (fmi2Real * len(names))()

    def set(self, values) -> None:
        self.values[:] = values
        self.slave.fmu.fmi2SetReal(self.slave.fmu.component, self.vr, self.n, self.values)

    def get(self) -> list[float]:
        self.slave.fmu.fmi2GetReal(self.slave.fmu.component, self.vr, self.n, self.values)
        return list(self.values)


_REALS = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p)
_DO_STEP = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)


class _Calls:
    """A loaded FMU's ``fmi2GetReal``, ``fmi2SetReal`` and ``fmi2DoStep`` as bare C calls,
    for the co-simulation's hot loop: the values are passed as addresses into NumPy
    arrays, so a sample's signals go from one FMU to the other and into the record
    without a Python float in between, and FMPy's two Python layers per call (its
    logging and status check) are left out. The caller checks each status:
    :meth:`failed` raises what FMPy would have (``FMICallException``) for one above
    ``fmi2Warning``."""

    def __init__(self, slave: Slave):
        self.slave = slave
        dll = slave.fmu.dll
        address = lambda name: ctypes.cast(getattr(dll, name), ctypes.c_void_p).value  # noqa: E731
        self.component = slave.fmu.component.value if hasattr(slave.fmu.component, "value") else slave.fmu.component
        self.get = _REALS(address("fmi2GetReal"))
        self.set = _REALS(address("fmi2SetReal"))
        self.do_step = _DO_STEP(address("fmi2DoStep"))
        self._keep: list[ctypes.Array] = []

    def refs(self, names: list[str]) -> tuple[int, int]:
        """The address and count of a value-reference array for ``names`` (kept alive here)."""
        vr = self.slave.vrs(names)
        self._keep.append(vr)
        return ctypes.addressof(vr), len(names)

    @staticmethod
    def failed(function: str, status: int) -> None:
        raise FMICallException(function=function, status=status)


def _rows(a: np.ndarray) -> tuple[int, int]:
    """The address of a C-contiguous 2-D array's first row, and the stride between rows."""
    assert a.flags.c_contiguous and a.dtype == np.float64
    return a.ctypes.data, a.strides[0]


#: The measured pose's columns of a run with sensing (what the controllers were given).
MEASURED = ("x_meas", "y_meas", "theta_meas")


def signals(motors: list[str], measured: bool = False) -> tuple[str, ...]:
    """The columns of a run's record, for the motor ports ``motors`` (``u1 .. uN``),
    and with ``measured`` the measured pose (:data:`MEASURED`) last."""
    return ("t", "x_d", "y_d", "theta_d", *POSE, *VELOCITY, "e_x", "e_y", "e_theta", *motors, *DISTURBANCE,
            *(MEASURED if measured else ()))


def motor_ports(slave: "Slave | NativeSlave") -> list[str]:
    """The motor-voltage ports of a loaded FMU (the plant's inputs, a controller's
    outputs), as its modelDescription (rendered from its FmuSpec) lists them (found once
    per instance: a study asks for every run)."""
    ports = getattr(slave, "_motor_ports", None)
    if ports is None:
        ports = slave._motor_ports = [v.name for v in slave.md.modelVariables if is_motor(v.name)]
    return list(ports)


@dataclass
class Run:
    """A co-simulation's record: every signal at every sample, as a structured array."""

    controller: str
    data: np.ndarray
    plant_parameters: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.data[name]

    @property
    def sensed(self) -> bool:
        """Did the controllers see a measured pose (columns :data:`MEASURED`) rather than the true one?"""
        return MEASURED[0] in (self.data.dtype.names or ())


#: RAC's velocity sources: the plant's exact velocity outputs, or the backward
#: difference of the pose the controller is given, ``(q_k - q_{k-1}) / T_s`` (zero at
#: the first sample: the runs start at rest), as the paper's hardware computed it.
VELOCITY_SOURCES = ("exact", "differenced")


#: The delays :func:`closed_loop` can put on the controller's output, in samples.
OUTPUT_DELAYS = (0, 1)


#: The masters :func:`closed_loop` runs on: the native one (C, the default) and FMPy's.
MASTERS = ("native", "fmpy")


def master_of(plant_fmu: object, controller_fmu: object, master: str = "native") -> str:
    """The master that runs FMUs given as these: an open :class:`Slave` runs on FMPy's,
    a :class:`NativeSlave` on the native one, paths on ``master`` (:data:`MASTERS`).
    Raises :class:`ConfigError` for an unknown master or instances of both."""
    if master not in MASTERS:
        raise ConfigError("--master", master, " or ".join(MASTERS))
    kinds = {"fmpy" if isinstance(f, Slave) else "native" for f in (plant_fmu, controller_fmu)
             if isinstance(f, (Slave, NativeSlave))}
    if len(kinds) > 1:
        raise ConfigError("FMU instances", "one of each master", "both instances of one master")
    return kinds.pop() if kinds else master


class _reused:
    """A :class:`Slave` or :class:`NativeSlave` handed in by the caller, reset for a new
    run and kept open after it (a study reuses one instance per FMU and worker; the
    native master resets its instances itself, in C); a path gives a fresh instance of
    ``kind``'s master, closed after the run."""

    def __init__(self, fmu: "str | Path | Slave | NativeSlave", name: str, kind: str = "fmpy"):
        self.given = isinstance(fmu, (Slave, NativeSlave))
        if self.given:
            self.slave = fmu
        else:
            self.slave = Slave(fmu, name) if kind == "fmpy" else _native(fmu, name)

    def __enter__(self) -> "Slave | NativeSlave":
        if self.given and isinstance(self.slave, Slave):
            self.slave.messages.clear()
            with fmu_errors(self.slave, 0.0, "reset"):
                self.slave.fmu.reset()
        return self.slave

    def __exit__(self, *exc: object) -> None:
        if not self.given:
            self.slave.close()


def closed_loop(plant_fmu: "str | Path | Slave | NativeSlave", controller_fmu: "str | Path | Slave | NativeSlave",
                controller: str, reference: Reference, duration: float,
                plant_parameters: Mapping[str, float] | None = None, progress: Callable[[float], None] | None = None,
                rac_velocity: str = "exact", sensing: Sensing | None = None, sensing_stream: Sequence[int] = (),
                master: str = "native", output_delay: int = 0) -> Run:
    """Co-simulate ``controller`` ("pofc" or "rac") on the plant for ``duration`` seconds.

    The sample time is the controller FMU's own (baked into its C). ``plant_parameters``
    are start values of the plant FMU's parameters (the robot's true parameters, initial
    posture, unmodeled effects, payload). Either FMU may be given as an open
    :class:`Slave` (FMPy's master) or :class:`NativeSlave` (the native one) instead of a
    path: it is reset (``fmi2Reset``) and reused, and left open; FMUs given as paths run
    on ``master`` (:data:`MASTERS`, see :func:`master_of`). ``rac_velocity`` is one of
    :data:`VELOCITY_SOURCES` (``differenced`` differences the pose the controller is
    given). ``sensing`` (:mod:`omr_codegen.sensing`; None or off: the true pose) decides
    the pose the controllers see; the record then has the measured pose beside the true
    one (the errors ``e_*`` stay the true ones), and ``sensing_stream`` are extra seed
    words for its noise. ``output_delay`` (:data:`OUTPUT_DELAYS`, FMPy's master only) is
    0 for this schedule, or 1 for one sample of delay on the controller's output: the
    plant steps from t_k with the command the controller gives at t_k before it is
    given sample k's inputs (its outputs after its step to t_k, with sample k - 1's
    inputs held; at k = 0 after sample 0's are set), as a master that steps every FMU
    first and then transfers the values applies it (libcosim's fixed-step algorithm);
    the record's motor columns are then the commands applied. Returns a :class:`Run`,
    the same bits from either master.
    """
    check_controller(controller)
    if rac_velocity not in VELOCITY_SOURCES:
        raise ConfigError("rac_velocity", rac_velocity, " or ".join(VELOCITY_SOURCES))
    if output_delay not in OUTPUT_DELAYS:
        raise ConfigError("output_delay", output_delay, " or ".join(map(str, OUTPUT_DELAYS)) + " samples")
    kind = master_of(plant_fmu, controller_fmu, master)
    if output_delay and kind != "fmpy":
        raise ConfigError("output_delay", output_delay, "0 on the native master (FMPy's master, master='fmpy', "
                          "runs with a delay)")
    params = dict(plant_parameters or {})
    plant_use, ctrl_use = _reused(plant_fmu, "plant", kind), _reused(controller_fmu, controller, kind)
    with plant_use as plant, ctrl_use as ctrl:
        plan = plan_loop(plant, ctrl, controller, reference, duration, params, rac_velocity, sensing, sensing_stream)
        if isinstance(plant, NativeSlave):
            _run_native(plant, ctrl, plan.native_arrays(plant, ctrl), (plant_use.given, ctrl_use.given), progress)
        else:
            _run_fmpy(plant, ctrl, plan, progress, output_delay)
    if progress:
        progress(1.0)
    return plan.record()


_LAST_REFERENCE = threading.local()


def _reference_samples(reference: Reference, n: int, T_s: float) -> tuple[np.ndarray, ...]:
    """``reference`` at samples 0 .. n (each (n + 1) x 3, read-only), the last ones kept:
    a study's runs of one task share its reference object, and evaluating it is a tenth
    of a run's own Python."""
    last = getattr(_LAST_REFERENCE, "value", None)
    if last is not None and last[0] is reference and last[1] == (n, T_s):
        return last[2]
    samples = tuple(a.T for a in reference(np.arange(n + 1) * T_s))
    for a in samples:
        a.flags.writeable = False
    _LAST_REFERENCE.value = (reference, (n, T_s), samples)
    return samples


@dataclass
class LoopPlan:
    """One closed-loop run, before it runs: its samples, the names each transfer
    carries, and the three arrays the FMUs fill in, a row per sample (the plant's
    outputs ``y``; the controller's inputs ``c_in``, the reference columns set here, the
    pose it is given written each sample; its outputs ``c_out``). Made by
    :func:`plan_loop`; :meth:`record` turns the filled arrays into the :class:`Run`."""

    controller: str
    T_s: float
    n: int
    params: dict[str, float]
    motors: list[str]
    shafts: list[str]
    direct: list[str]   # read from the plant straight into the controller's first inputs
    inputs: list[str]
    outputs: list[str]
    ref_at: int
    vel_at: int | None  # RAC's differenced velocity's first input column
    sensor: PoseSensor | None
    y: np.ndarray
    c_in: np.ndarray
    c_out: np.ndarray

    def native_arrays(self, plant: "Slave | NativeSlave", ctrl: "Slave | NativeSlave") -> "native_master.LoopArrays":
        """The run as the native master's :class:`~omr_codegen.native_master.LoopArrays`
        (the same arrays, filled in place), value references from ``plant`` and ``ctrl``."""
        vr = lambda slave, names: np.array([slave.vr[name] for name in names], dtype=np.uint32)  # noqa: E731
        return native_master.LoopArrays(
            self.n, self.T_s, vr(plant, list(self.params)), np.array([float(v) for v in self.params.values()]),
            vr(plant, POSE + VELOCITY + self.shafts), vr(plant, self.direct), vr(plant, self.motors),
            vr(ctrl, self.inputs), vr(ctrl, self.outputs), self.y, self.c_in, self.c_out, self.vel_at, self.sensor)

    def record(self) -> Run:
        """The filled arrays as the run's :class:`Run`."""
        n, y, c_in, c_out, ref_at = self.n, self.y, self.c_in, self.c_out, self.ref_at
        sensed = self.sensor is not None
        data = np.zeros(n + 1, dtype=[(s, "f8") for s in signals(self.motors, sensed)])
        data["t"] = np.arange(n + 1) * self.T_s
        for j, name in enumerate(REFERENCE):
            data[name] = c_in[:, ref_at + j]
        for j, name in enumerate(POSE + VELOCITY):
            data[name] = y[:, j]
        for j, name in enumerate(POSE):
            data[f"e_{name}"] = y[:, j] - c_in[:, ref_at + j]
        for j, name in enumerate(self.outputs):
            data[name] = c_out[:, j]
        if sensed:
            for j, name in enumerate(MEASURED):
                data[name] = c_in[:, j]
        return Run(self.controller, data, self.params)


def plan_loop(plant: "Slave | NativeSlave", ctrl: "Slave | NativeSlave", controller: str, reference: Reference,
              duration: float, params: Mapping[str, float], rac_velocity: str = "exact",
              sensing: Sensing | None = None, sensing_stream: Sequence[int] = ()) -> LoopPlan:
    """The :class:`LoopPlan` of :func:`closed_loop` on two loaded FMUs (either master's);
    raises :class:`ConfigError` for a controller of other motors, an unknown plant
    parameter or a run beyond :data:`MAX_SAMPLES`."""
    differenced = controller == "rac" and rac_velocity == "differenced"
    params = dict(params)
    T_s = sample_time(ctrl)
    n = sample_count(duration, T_s)
    motors = motor_ports(plant)
    if motor_ports(ctrl) != motors:
        raise ConfigError("controller FMU", ctrl.path.name, f"a controller of the plant's {len(motors)} motors "
                          f"({', '.join(motors)}), not of {', '.join(motor_ports(ctrl)) or 'none'}")
    nu = len(motors)
    sensor, shafts = None, []
    if sensing is not None and sensing.enabled:
        start = {v.name: float(v.start) for v in plant.md.modelVariables if v.causality == "parameter"}
        sensor = PoseSensor(sensing, nominal_wheel_map(start, nu), T_s, n, tuple(sensing_stream))
        if sensing.encoders is not None:
            shafts = shaft_names(nu)
    q_d_all, dq_d_all, ddq_d_all = _reference_samples(reference, n, T_s)
    unknown = sorted(set(params) - set(plant.vr))
    if unknown:
        raise ConfigError("plant parameter", unknown[0], f"one of the plant FMU's parameters")
    inputs = POFC_INPUTS if controller == "pofc" else RAC_INPUTS
    outputs = motors + DISTURBANCE if controller == "pofc" else motors
    y = np.zeros((n + 1, len(POSE + VELOCITY + shafts)))
    c_in = np.zeros((n + 1, len(inputs)))
    c_out = np.zeros((n + 1, len(outputs)))
    # the input columns, by the controller's own input list (both start with the pose)
    ref_at = inputs.index(REFERENCE[0])
    c_in[:, ref_at:ref_at + 3] = q_d_all
    vel_at = None
    if controller == "rac":
        rates_at, vel_at = inputs.index(REFERENCE_RATES[0]), inputs.index(VELOCITY[0])
        c_in[:, rates_at:rates_at + 3], c_in[:, rates_at + 3:rates_at + 6] = dq_d_all, ddq_d_all
    # the pose (and for RAC's exact velocity, the velocity) the controller is given,
    # read from the plant straight into its inputs when it is the true one
    direct = POSE + VELOCITY if controller == "rac" and not differenced else POSE
    return LoopPlan(controller, T_s, n, params, motors, shafts, direct, list(inputs), outputs, ref_at,
                    vel_at if differenced else None, sensor, y, c_in, c_out)


def _native(fmu: "str | Path", name: str) -> NativeSlave:
    """A fresh :class:`NativeSlave`, its failure to load as an :class:`FmuError`."""
    try:
        return NativeSlave(fmu, name)
    except RuntimeError as exc:
        raise FmuError(Path(fmu).name, 0.0, "fmi2Instantiate", str(exc)) from None


def _run_native(plant: NativeSlave, ctrl: NativeSlave, arrays: "native_master.LoopArrays",
                reset: tuple[bool, bool], progress: Callable[[float], None] | None) -> None:
    """The closed loop on the native master (``reset``: each instance was handed in, so
    reset first); an FMU's refusal as an :class:`FmuError`."""
    try:
        native_master.run(plant, ctrl, arrays, reset=reset, progress=progress)
    except native_master.NativeFailure as failure:
        who = plant if failure.who == 0 else ctrl
        raise FmuError(who.path.name, failure.time, failure.function, who.last_error()) from None


def _run_fmpy(plant: Slave, ctrl: Slave, plan: LoopPlan, progress: Callable[[float], None] | None,
              output_delay: int = 0) -> None:
    """The closed loop on FMPy's master (the reference), filling in the plan's arrays;
    ``output_delay``: see :func:`closed_loop`."""
    params, direct, shafts, motors, inputs, outputs = (plan.params, plan.direct, plan.shafts, plan.motors,
                                                       plan.inputs, plan.outputs)
    y, c_in, c_out, vel_at, sensor, n, T_s = plan.y, plan.c_in, plan.c_out, plan.vel_at, plan.sensor, plan.n, plan.T_s
    with fmu_errors(plant, 0.0, "initialization"):
        plant.initialize(params)
    with fmu_errors(ctrl, 0.0, "initialization"):
        ctrl.initialize()
    pc, cc = _Calls(plant), _Calls(ctrl)
    p_comp, c_comp = pc.component, cc.component
    p_get, p_set, p_step, c_get, c_set, c_step = pc.get, pc.set, pc.do_step, cc.get, cc.set, cc.do_step
    y_vr, y_n = pc.refs(POSE + VELOCITY + shafts)
    d_vr, d_n = pc.refs(direct)
    u_vr, u_n = pc.refs(motors)
    i_vr, i_n = cc.refs(inputs)
    o_vr, o_n = cc.refs(outputs)
    y_at, y_row = _rows(y)
    i_at, i_row = _rows(c_in)
    o_at, o_row = _rows(c_out)
    report_every = max(1, n // 20)
    t, who = 0.0, plant
    try:
        for k in range(n + 1):
            t, who = k * T_s, plant
            status = p_get(p_comp, y_vr, y_n, y_at + k * y_row)
            if status > 1:
                pc.failed("fmi2GetReal", status)
            if sensor is None:
                status = p_get(p_comp, d_vr, d_n, i_at + k * i_row)
                if status > 1:
                    pc.failed("fmi2GetReal", status)
            else:
                c_in[k, :3] = sensor.measure(k, y[k, :3], y[k, 6:])
            if vel_at is not None and k > 0:
                c_in[k, vel_at:vel_at + 3] = (c_in[k, :3] - c_in[k - 1, :3]) / T_s
            who = ctrl
            delayed = output_delay and k > 0
            if delayed:  # the command before sample k's inputs reach the controller
                status = c_get(c_comp, o_vr, o_n, o_at + k * o_row)
                if status > 1:
                    cc.failed("fmi2GetReal", status)
            status = c_set(c_comp, i_vr, i_n, i_at + k * i_row)
            if status > 1:
                cc.failed("fmi2SetReal", status)
            if not delayed:
                status = c_get(c_comp, o_vr, o_n, o_at + k * o_row)
                if status > 1:
                    cc.failed("fmi2GetReal", status)
            if k == n:
                break
            who = plant
            status = p_set(p_comp, u_vr, u_n, o_at + k * o_row)
            if status > 1:
                pc.failed("fmi2SetReal", status)
            status = p_step(p_comp, t, T_s, 1)
            if status > 1:
                pc.failed("fmi2DoStep", status)
            who = ctrl
            status = c_step(c_comp, t, T_s, 1)
            if status > 1:
                cc.failed("fmi2DoStep", status)
            if progress and k % report_every == 0:
                progress(k / n)
    except FMICallException as exc:
        raise FmuError(who.path.name, t, exc.function, who.last_error()) from None


CONTROLLERS = ("pofc", "rac")


def sample_time(slave: Slave) -> float:
    """A controller FMU's sample time (its constant ``T_s``, baked into its C)."""
    return float(next(v.start for v in slave.md.modelVariables if v.name == "T_s"))


def sample_count(duration: float, T_s: float, field: str = "duration") -> int:
    """The number of samples of a run, refused (:class:`ConfigError`) beyond :data:`MAX_SAMPLES`."""
    n = round(duration / T_s)
    if n > MAX_SAMPLES:
        raise ConfigError(field, duration, f"a run of at most {MAX_SAMPLES:,} samples of T_s = {T_s:g} s "
                          f"(<= {MAX_SAMPLES * T_s:g} s)")
    return int(n)


class fmu_errors:
    """Turn FMPy's ``FMICallException`` inside the ``with`` into a one-line :class:`FmuError`
    naming the FMU, the simulation time and the FMU's own log message."""

    def __init__(self, slave: Slave, time: float, what: str):
        self.slave, self.time, self.what = slave, time, what

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, exc, tb) -> bool:
        if isinstance(exc, FMICallException):
            raise FmuError(self.slave.path.name, self.time, exc.function, self.slave.last_error()) from None
        return False


def check_controller(controller: str) -> None:
    """Raise :class:`ConfigError` unless ``controller`` is one of :data:`CONTROLLERS`."""
    if controller not in CONTROLLERS:
        raise ConfigError("--controller", controller, " or ".join(CONTROLLERS))


def simulate(scenario: Scenario, controller: str, fmus: Mapping[str, Path], payload: bool = True,
             progress: Callable[[float], None] | None = None, rac_velocity: str = "exact",
             master: str = "native") -> Run:
    """Run a scenario with ``controller`` ("pofc" or "rac") through the FMUs.

    ``fmus`` maps ``omr_plant``, ``omr_pofc``, ``omr_rac`` to built FMUs (see
    :func:`omr_codegen.fmu.build_fmus`); ``payload=False`` leaves the payload out.
    The plant carries the scenario's unmodeled effects; the controllers were generated
    from the nominal robot spec, and see the pose the scenario's sensing gives them.
    ``rac_velocity``, ``master``: see :func:`closed_loop`.
    """
    check_controller(controller)
    return closed_loop(fmus["omr_plant"], fmus[f"omr_{controller}"], controller, scenario.reference,
                       scenario.duration, scenario.plant_parameters(payload), progress, rac_velocity,
                       sensing=scenario.sensing, master=master)
