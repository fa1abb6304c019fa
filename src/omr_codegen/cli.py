"""The ``omr-codegen`` command line: one verb per pipeline stage.

Every error prints one line, never a traceback. Exit statuses, the same for every
verb: 0 success (the certificate holds), 1 a certificate check fails (each failing
check named), 2 bad input (a file, key, value, option or path: the line names it,
its value and what was expected), 3 a build or co-simulation failure (the
compiler's or the FMU's own message), 130 interrupted, 141 stdout closed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import time
from typing import Any, Callable, Sequence

from omr_codegen import __version__
from omr_codegen.errors import ConfigError, DesignError, OmrError, UsageError
from omr_codegen.fsutil import TMP_MARK, output_dir, scratch_directory

PROG = "omr-codegen"

#: Where `compile` builds by default.
DEFAULT_BUILD = "build/controller"

#: What `compile` builds there (the generated Makefile's `all`).
COMPILE_OUTPUTS = ("example", "example.o", "libomr_controller.a", "omr_pofc.o", "omr_rac.o")


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message, self.prog)


#: A number as the options take it: ASCII digits, an optional sign, point and exponent.
#: Python's own float() and int() also take other scripts' digits (``٣``) and
#: underscores (``1_0``), which no user means as a number.
_DECIMAL = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_INTEGER = re.compile(r"[+-]?[0-9]+")


def _positive_float(name: str, text: str) -> float:
    """A CLI option as a finite, positive, normal (not subnormal) double, written in
    ASCII decimal (``10``, ``2.5``, ``1e3``)."""
    if not _DECIMAL.fullmatch(text):
        raise ConfigError(name, text[:40] + ("..." if len(text) > 40 else ""), "a finite number > 0, written in "
                          "decimal digits 0-9 (such as 10, 2.5 or 1e3)")
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(name, text, "a finite number > 0") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(name, text, "a finite number > 0")
    if value < sys.float_info.min:
        raise ConfigError(name, text, "a finite number > 0, not subnormal")
    return value


def _bounded_int(name: str, text: str, maximum: int, minimum: int = 1, note: str = "") -> int:
    """A CLI option as an integer from ``minimum`` to ``maximum`` (``note``: what the
    error line adds, e.g. what 0 means)."""
    shown = text if len(text) <= 40 else text[:40] + "..."
    try:
        if not _INTEGER.fullmatch(text):
            raise ValueError(text)
        value = int(text)
    except ValueError:
        raise ConfigError(name, shown, f"an integer from {minimum} to {maximum}{note}") from None
    if not minimum <= value <= maximum:
        raise ConfigError(name, shown, f"an integer from {minimum} to {maximum}{note}")
    return value


def _print_json(obj: Any) -> None:
    """Print ``obj`` as strict JSON: a non-finite number is an error, never ``Infinity``."""
    try:
        text = json.dumps(obj, indent=2, allow_nan=False)
    except ValueError:
        raise ConfigError("output", "a non-finite number", "finite values (the inputs overflow double "
                          "precision)") from None
    print(text)


def _table(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows)


def _warn(line: str) -> None:
    print(f"{PROG}: warning: {line}", file=sys.stderr)


# --------------------------------------------------------------------------- #
# Stages, composed (each takes the previous stage's product)
# --------------------------------------------------------------------------- #


class _Inputs:
    """The robot and controller a command works on, and each stage's product, computed
    once on first use: robot spec -> model -> controller (designed or resolved) ->
    lowered functions -> certificate.

    Without ``--controller-config``, the built-in paper robot gets the paper's gains
    (the reproduction of its experiments) and any other robot gains designed for it
    (:func:`omr_codegen.design.design_gains`); :attr:`controller_source` says which."""

    def __init__(self, args: argparse.Namespace):
        from omr_codegen.spec import is_paper_robot, load_controller, load_robot

        self.robot = load_robot(getattr(args, "robot", None))
        path = getattr(args, "controller_config", None)
        self._file = load_controller(path) if path is not None else None  # read (and refused) up front
        self._design = path is None and not is_paper_robot(self.robot)
        self.controller_source = (f"the controller file {path}" if path is not None else
                                  "gains designed for this robot (no --controller-config; `omr-codegen gains "
                                  "--design` prints them)" if self._design else
                                  "the paper's gains (the built-in controller file, for the paper's robot)")
        self.precision = getattr(args, "precision", "double")
        self._model = self._controller = self._lowered = self._certificate = self._passivity = None

    def _key(self, controller: bool = False, **more: Any) -> dict[str, Any]:
        """A cache key's parts (:mod:`omr_codegen.cache`): the robot, and with
        ``controller`` the controller file and the precision, then ``more``."""
        parts: dict[str, Any] = {"robot": self.robot.as_dict()}
        if controller:
            parts.update(controller=self._file.as_dict() if self._file is not None else None, design=self._design,
                         precision=self.precision)
        return {**parts, **more}

    @property
    def model(self):
        from omr_codegen import cache
        from omr_codegen.model import derive

        if self._model is None:
            self._model = cache.memo("model", self._key(), lambda: derive(self.robot))
        return self._model

    @property
    def T_s(self) -> float:
        """The sample time (known before any design: a design keeps the built-in file's)."""
        from omr_codegen.spec import load_controller

        return (self._file or load_controller()).T_s

    @property
    def controller(self):
        """The controller spec, its input gain in numbers (:func:`~omr_codegen.pipeline.default_controller`)."""
        from omr_codegen import cache
        from omr_codegen.pipeline import default_controller
        from omr_codegen.spec import load_controller

        if self._controller is None:
            given = None if self._design else (self._file or load_controller())
            # gains all in numbers are the controller itself (no derivation, no cache entry);
            # a design or an input-gain rule derives the model, only then
            self._controller = given if given is not None and given.resolved else cache.memo(
                "controller", self._key(controller=True),
                lambda: default_controller(self.robot, self._file, model=lambda: self.model))
        return self._controller

    @property
    def lowered(self):
        from omr_codegen.lower import lower

        if self._lowered is None:
            self._lowered = lower(self.model, self.robot, self.controller, self.precision)
        return self._lowered

    @property
    def passivity(self):
        """The model's passivity proof: gain-independent, so made once for every controller."""
        from omr_codegen import cache
        from omr_codegen.passivity import certify

        if self._passivity is None:
            self._passivity = cache.memo("passivity", self._key(), lambda: certify(self.model, self.robot))
        return self._passivity

    @property
    def certificate(self):
        from omr_codegen.certificate import certify_pipeline

        if self._certificate is None:
            self._certificate = self.certificate_of(self.controller, lambda: certify_pipeline(self.lowered,
                                                                                               self.passivity))
        return self._certificate

    def certificate_of(self, controller, make: Callable[[], Any]):
        """The certificate ``make()`` gives for this robot with ``controller`` (cached)."""
        from omr_codegen import cache

        return cache.memo("certificate", self._key(controller=True, resolved=controller.as_dict()), make)

    @property
    def lowered_later(self):
        """:attr:`lowered`, made only when more than its robot, controller and precision is
        asked of it: a stage whose product is in the cache never derives or lowers."""
        return _LoweredLater(self)

    def lowered_for(self, controller):
        """The same robot's model lowered with another controller (e.g. K_d = 0)."""
        from omr_codegen.lower import lower

        return lower(self.model, self.robot, controller, self.precision)


class _LoweredLater:
    """Stands in for ``inputs.lowered`` (:attr:`_Inputs.lowered_later`)."""

    def __init__(self, inputs: _Inputs):
        from omr_codegen import precision as precisions

        self.robot, self.controller = inputs.robot, inputs.controller
        self.precision = precisions.get(inputs.precision).name
        self._inputs = inputs

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inputs.lowered, name)


def _check_plant(inputs: _Inputs, scenarios: list[Any], args: argparse.Namespace, fixed: str = "") -> None:
    """Refuse a robot whose plant the FMU's fixed-step RK4 cannot integrate in one of
    ``scenarios`` (:func:`omr_codegen.scenarios.check_plant_step`), before any build;
    ``fixed`` is the advice where the scenarios are not the user's to edit."""
    from omr_codegen.scenarios import check_plant_step

    robot_where = getattr(args, "robot", None) or "<built-in robot.toml>"
    from omr_codegen import cache

    for scenario in scenarios:  # a refusal raises, so only a pass is cached
        cache.memo("plant-step", inputs._key(scenario=scenario.digest(), T_s=inputs.T_s),
                   lambda: check_plant_step(scenario, inputs.model, inputs.robot, inputs.T_s, robot_where, fixed))


#: What the report says when its (shipped) scenarios need a smaller plant step.
_REPORT_STEP = ("the report runs the shipped scenarios at the plant FMU's default step, so this robot cannot be "
                "reported; co-simulate it with `simulate --scenario FILE`, a copy of the scenario that sets h_max "
                "under [plant]")


def _fmus_for(inputs: _Inputs, args: argparse.Namespace, scratch: str) -> dict[str, Any]:
    """The FMUs a co-simulating verb uses: ``--fmus DIR`` (checked to be built from these
    inputs) or, by default, built afresh in the command's scratch directory."""
    from pathlib import Path

    from omr_codegen.emit import make_stamp, require_certificate
    from omr_codegen.fmu import compile_fmus, load_fmus

    if getattr(args, "fmus", None) is not None:
        return load_fmus(output_dir(args.fmus, "", "--fmus"), inputs.robot, inputs.controller,
                         precision=inputs.precision)
    require_certificate(inputs.certificate, args.allow_uncertified)
    stamp = make_stamp(inputs.robot, inputs.controller, inputs.certificate, inputs.precision)
    return compile_fmus(inputs.lowered_later, stamp, Path(scratch) / "fmu")


# --------------------------------------------------------------------------- #
# Verbs
# --------------------------------------------------------------------------- #


def cmd_robot(args: argparse.Namespace) -> int:
    from omr_codegen.schema import with_schema_uri
    from omr_codegen.spec import EXAMPLE_ROBOTS, example_robot_text, robot_text

    if args.example is not None:
        if args.robot is not None:
            raise ConfigError("--example", args.example, "either --example or --robot, not both")
        if args.example not in EXAMPLE_ROBOTS:
            raise ConfigError("--example", args.example, f"one of {', '.join(EXAMPLE_ROBOTS)}")
        sys.stdout.write(with_schema_uri(example_robot_text(args.example), "robot"))
        return 0
    text = robot_text(args.robot)
    sys.stdout.write(text if args.robot is not None else with_schema_uri(text, "robot"))
    return 0


def cmd_schema(args: argparse.Namespace) -> int:
    from omr_codegen.schema import KINDS, shipped_schema_text

    if args.kind not in KINDS:
        raise ConfigError("schema", args.kind, f"one of {', '.join(KINDS)}")
    sys.stdout.write(shipped_schema_text(args.kind))
    return 0


def cmd_derive(args: argparse.Namespace) -> int:
    import sympy as sp

    from omr_codegen.model import numeric_matrices

    inputs = _Inputs(args)
    robot, model = inputs.robot, inputs.model
    mats = model.matrices()
    if args.json:
        out: dict[str, Any] = {name: [[sp.sstr(e) for e in row] for row in mat.tolist()] for name, mat in mats.items()}
        out["p0"], out["p1"], out["p2"] = (sp.sstr(model.p0), sp.sstr(model.p1), sp.sstr(model.p2))
        out["symbols"] = {"q": ["x", "y", "theta"], "dq": ["dx", "dy", "dtheta"], "parameters": list(robot.parameters())}
        out["robot"] = robot.as_dict()
        out["numeric"] = {
            name: [[float(e) if e.is_number else sp.sstr(e) for e in row] for row in mat.tolist()]
            for name, mat in numeric_matrices(model, robot).items()
        }
        _print_json(out)
        return 0
    print("Eq. 1 derived from first principles: M qdd + C qd + D qd = B(theta) u\n")
    for name, mat in mats.items():
        print(f"{name} =")
        print(sp.pretty(mat, use_unicode=True, wrap_line=False))
        print()
    print(f"p0 = {model.p0},  p1 = {model.p1},  p2 = {model.p2}\n")
    print("At this robot:")
    for name, mat in numeric_matrices(model, robot).items():
        print(f"{name} = {sp.sstr(mat.applyfunc(lambda e: sp.Float(e, 6) if e.is_number else e))}")
    return 0


def cmd_verify(args: argparse.Namespace) -> int:
    inputs = _Inputs(args)
    cert = inputs.certificate
    loop = cert.closed_loop
    if args.json:
        _print_json({**cert.as_dict(), "sha256": cert.digest(), "controller": inputs.controller.as_dict(),
                     "controller_source": inputs.controller_source,
                     "closed_loop": loop.as_dict() if loop is not None else None})
    else:
        print(f"controller: {inputs.controller_source}")
        print(f"  {_gains_text(inputs.controller)}\n")
        rows = [("check", "holds", "detail")]
        rows += [(c.name, "yes" if c.holds else "NO", c.detail) for c in cert.checks]
        print(_table(rows))
        if loop is not None:
            print("\n" + "\n".join(loop.lines()))
        print(f"\n{len(cert.checks) - len(cert.failures)} of {len(cert.checks)} checks hold")
    return 0 if cert.holds else 1


def _gains_text(controller) -> str:
    """A controller's gains on one line."""
    g, r = controller.pofc, controller.rac

    def vec(v) -> str:
        return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"

    return (f"POFC p = {g.order}, Lambda = {vec(g.Lambda)}, K_d = {vec(g.K_d)}, omega_o = {vec(g.omega_o)}, "
            f"b_hat = {vec(g.b_hat)} ({g.rule()}); RAC K_p = {vec(r.K_p)}, K_d = {vec(r.K_d)}; "
            f"T_s = {controller.T_s:g} s, u_max = {controller.u_max:g} V")


def cmd_gains(args: argparse.Namespace) -> int:
    import sympy as sp

    from omr_codegen.lower import to_double
    from omr_codegen.observer import observer_gains, verify_observer
    from omr_codegen.spec import MAX_OBSERVER_ORDER

    if args.design:
        return _design(args)
    for name, given in (("--robot", args.robot), ("--controller-config", args.controller_config),
                        ("--out", args.out)):
        if given is not None:
            raise ConfigError(name, given, "only with --design (the observer gains need just --order and --omega)")
    for name, given in (("--order", args.order), ("--omega", args.omega)):
        if given is None:
            raise ConfigError(name, "<missing>", "an option of `gains` (or --design, which designs every gain)")
    order = _bounded_int("--order", args.order, MAX_OBSERVER_ORDER)
    omega = _positive_float("--omega", args.omega)
    gains = observer_gains(order, omega)
    values = [to_double(g) for g in gains]
    if not all(math.isfinite(v) and v >= sys.float_info.min for v in values):
        raise ConfigError("--omega", args.omega, f"a pole location whose gains up to omega^{order + 2} are finite "
                          "and normal in double precision")
    cert = verify_observer(order, omega)
    s = sp.Symbol("s")
    poly = s ** (order + 2) + sum(g * s**i for i, g in enumerate(gains))
    if args.json:
        _print_json({
            "order": order, "omega": omega, "lambda": values,
            "polynomial": sp.sstr(poly), "holds": cert.holds, "checks": [c.as_dict() for c in cert.checks],
        })
    else:
        rows = [("gain", "value", "binomial form")]
        rows += [(f"lambda_{i}", f"{v:.10g}", f"C({order + 2},{i}) omega^{order + 2 - i}")
                 for i, v in enumerate(values)]
        print(_table(rows))
        print(f"\neta(s) = {sp.sstr(poly)} = (s + {omega:g})^{order + 2}")
        for c in cert.checks:
            print(f"{'holds' if c.holds else 'FAILS'}: {c.name}: {c.detail}")
    return 0 if cert.holds else 1


def _design(args: argparse.Namespace) -> int:
    """``gains --design``: the controller file designed for ``--robot`` (T_s and u_max
    from ``--controller-config``), printed or written to ``--out DIR/controller.toml``."""
    from omr_codegen.design import controller_toml, design_gains
    from omr_codegen.fsutil import publish
    from omr_codegen.spec import load_controller, load_robot

    for name, given in (("--order", args.order), ("--omega", args.omega)):
        if given is not None:
            raise ConfigError(name, given, "no --order or --omega with --design (it designs them)")
    robot = load_robot(args.robot)
    base = load_controller(args.controller_config) if args.controller_config is not None else None
    out = output_dir(args.out, "") if args.out is not None else None
    from omr_codegen import cache
    from omr_codegen.model import derive

    design = design_gains(cache.memo("model", {"robot": robot.as_dict()}, lambda: derive(robot)), robot, base)
    robot_where = args.robot if args.robot is not None else "<built-in robot.toml>"
    base_where = args.controller_config if args.controller_config is not None else "<built-in controller.toml>"
    text = controller_toml(design, robot_where, robot.digest(), base_where)
    gate = design.analysis.window is not None and design.analysis.window.contains(*_gate())
    if not gate:
        raise DesignError(f"no design found whose closed loop is stable for g in [{_gate()[0]:g}, {_gate()[1]:g}] "
                          f"({'; '.join(design.misses)})")
    for miss in design.misses:
        _warn(f"the design misses its target: {miss}")
    if args.json:
        _print_json({"controller": design.controller.as_dict(), "reasons": design.reasons, "tried": list(design.tried),
                     "target": {"window": design.target.window, "damping": design.target.damping,
                                "decay": design.target.decay},
                     "meets_target": design.meets_target, "misses": list(design.misses),
                     "closed_loop": design.analysis.as_dict(), "controller_toml": text})
    elif out is None:
        sys.stdout.write(text)
    if out is not None:
        published = publish({"controller.toml": text}, out, stage="gains", force=args.force, prune=False,
                            about={"generator": f"{PROG} {__version__}", "robot": robot.digest()})
        if not args.json:
            print(f"wrote {published.root / 'controller.toml'}")
    return 0


def _gate() -> tuple[float, float]:
    from omr_codegen.closedloop import GATE

    return GATE


def cmd_identify(args: argparse.Namespace) -> int:
    """``identify``: the robot identified from a log of voltages and encoder angles
    (:func:`omr_codegen.identify.identify`), printed or written to ``--out DIR/robot.toml``."""
    from omr_codegen import cache
    from omr_codegen.fsutil import check_outputs, publish
    from omr_codegen.identified import SIDECAR, sidecar_text
    from omr_codegen.identify import identify, parse_fixes, read_log
    from omr_codegen.model import derive
    from omr_codegen.spec import load_controller, load_robot

    if args.design_experiment:
        return _design_experiment(args)
    for name, given in (("--duration", args.duration), ("--arena", args.arena)):
        if given is not None:
            raise ConfigError(name, given, "no --duration or --arena without --design-experiment")
    if args.log is None:
        raise ConfigError("--log", "<missing>", "a log (CSV of t, u1..uN, phi1..phiN), or --design-experiment")
    robot = load_robot(args.robot)
    u_max = load_controller(args.controller_config).u_max
    fixes = parse_fixes(args.fix or [])
    out = output_dir(args.out, "") if args.out is not None else None
    if out is not None:
        check_outputs(["robot.toml", SIDECAR], out, stage="identify", force=args.force)
    log = read_log(args.log, robot.wheel_count, u_max)
    model = cache.memo("model", {"robot": robot.as_dict()}, lambda: derive(robot))
    result = identify(log, robot, model, fixes=fixes)
    text = result.robot_toml()
    if args.json:
        _print_json({**result.as_dict(), "robot_toml": text})
    elif out is None:
        sys.stdout.write(text)
    if out is not None:
        published = publish({"robot.toml": text, SIDECAR: sidecar_text(result)}, out, stage="identify",
                            force=args.force, prune=False,
                            about={"generator": f"{PROG} {__version__}", "nominal": robot.digest(),
                                   "log_sha256": log.sha256})
        if not args.json:
            print(f"wrote {published.root / 'robot.toml'}")
            print(f"wrote {published.root / SIDECAR} (the estimates and their covariance, for a study's "
                  "[uncertainty] identified)")
    return 0


def _design_experiment(args: argparse.Namespace) -> int:
    """``identify --design-experiment``: the voltages that excite ``--robot`` within u_max
    and its arena (:func:`omr_codegen.experiment.design_experiment`), written to
    ``--out DIR`` as ``experiment.csv`` and the open-loop scenario ``experiment.toml``."""
    from omr_codegen import cache
    from omr_codegen.experiment import DEFAULT_ARENA, SCENARIO_TOML, VOLTAGES_CSV, design_experiment, parse_arena
    from omr_codegen.fsutil import check_outputs, publish
    from omr_codegen.model import derive
    from omr_codegen.spec import load_controller, load_robot

    for name, given in (("--log", args.log), ("--fix", args.fix)):
        if given is not None:
            raise ConfigError(name, given, "no --log or --fix with --design-experiment (it designs the experiment "
                              "whose log identify then reads)")
    if args.out is None:
        raise ConfigError("--out", "<missing>", "a directory for experiment.csv and experiment.toml")
    if args.duration is None:
        raise ConfigError("--duration", "<missing>", "the experiment's length in seconds (such as 60)")
    duration = _positive_float("--duration", args.duration)
    arena = parse_arena(args.arena if args.arena is not None else DEFAULT_ARENA)
    robot = load_robot(args.robot)
    controller = load_controller(args.controller_config)
    out = output_dir(args.out, "")
    names = [VOLTAGES_CSV, SCENARIO_TOML]
    check_outputs(names, out, stage="identify-experiment", force=args.force)
    model = cache.memo("model", {"robot": robot.as_dict()}, lambda: derive(robot))
    experiment = design_experiment(model, robot, controller.u_max, controller.T_s, duration, arena)
    published = publish({VOLTAGES_CSV: experiment.csv_text(), SCENARIO_TOML: experiment.scenario_toml()}, out,
                        stage="identify-experiment", force=args.force, prune=False,
                        about={"generator": f"{PROG} {__version__}", "robot": robot.digest(),
                               "design": experiment.as_dict()})
    if args.json:
        _print_json({**experiment.as_dict(), "files": [str(published.root / n) for n in names]})
        return 0
    lo, hi = experiment.band
    x0, x1, y0, y1 = experiment.extent
    print(f"multisine {lo:.3g}-{hi:.3g} Hz (channel poles {', '.join(f'{p:.3g}' for p in experiment.poles)} 1/s), "
          f"amplitude {experiment.amplitude:.3g} V of u_max {experiment.u_max:g} V, {experiment.duration:g} s at "
          f"T_s = {experiment.T_s:g} s")
    print(f"nominal robot from the centre: x {x0:.2f} .. {x1:.2f} m, y {y0:.2f} .. {y1:.2f} m in the "
          f"{experiment.arena[0]:g} x {experiment.arena[1]:g} m arena")
    for name in names:
        print(f"wrote {published.root / name}")
    return 0


def cmd_generate(args: argparse.Namespace, inputs: "_Inputs | None" = None) -> int:
    from omr_codegen.emit import DEFAULT_OUT
    from omr_codegen.pipeline import generate_tree

    inputs = inputs or _Inputs(args)
    out = output_dir(args.out, DEFAULT_OUT)
    paths = generate_tree(inputs.lowered_later, inputs.certificate, out, force=args.force,
                          allow_uncertified=args.allow_uncertified)
    print(f"wrote {len(paths.files)} files to {paths.root} (build sha256 {paths.inputs_sha256[:12]}; "
          f"certificate {inputs.certificate.summary()})")
    for name in paths.files:
        print(f"  {name}")
    return 0


def cmd_compile(args: argparse.Namespace) -> int:
    """Build the generated controller library and example with the generated Makefile."""
    import subprocess
    from pathlib import Path

    from omr_codegen.emit import DEFAULT_OUT
    from omr_codegen.errors import BuildError
    from omr_codegen.fsutil import publish, read_tree

    out = output_dir(args.out, DEFAULT_BUILD)
    src = output_dir(args.generated, DEFAULT_OUT, "--generated") / "controller"
    if not (src / "Makefile").is_file():
        raise ConfigError("--generated", str(src.parent), "a generated tree (run `omr-codegen generate` first)")
    with scratch_directory("compile") as scratch:
        try:
            proc = subprocess.run(["make", "-s", "-C", str(src), f"O={scratch}"], capture_output=True, text=True)
        except FileNotFoundError:
            raise BuildError("make", str(src), "make is not installed") from None
        if proc.returncode != 0:
            raise BuildError.from_output("make", str(src), proc.stderr, proc.returncode)
        published = publish(read_tree(Path(scratch)), out, stage="compile", force=args.force, prune=True,
                            about={"generator": f"{PROG} {__version__}", "source": str(src.resolve())})
    print(f"built {len(published.files)} files into {published.root}: {', '.join(published.files)}")
    return 0


def cmd_fmu(args: argparse.Namespace, inputs: "_Inputs | None" = None) -> int:
    from omr_codegen.fmu import DEFAULT_FMU_DIR, build_fmus, check_variant

    check_variant(args.fmi, args.kind)  # before anything is derived
    inputs = inputs or _Inputs(args)
    built = build_fmus(inputs.lowered_later, inputs.certificate, output_dir(args.out, DEFAULT_FMU_DIR),
                       force=args.force, allow_uncertified=args.allow_uncertified, fmi=args.fmi, interface=args.kind)
    if args.kind == "me":
        print("the controllers are sampled: they have no Model Exchange form (build them with --kind cs)")
    _warn_platforms(built)
    for path in built.fmus.values():
        print(f"built {path} ({', '.join(built.platforms)})")
    return 0


def _warn_platforms(built: Any) -> None:
    """One warning line when the FMUs carry no win64 binary (mingw-w64 is not installed)."""
    from omr_codegen.fmu.compiler import PLATFORMS

    if "win64" not in built.platforms:
        _warn(f"{PLATFORMS['win64'].command()} not found: the FMUs carry no win64 binary "
              "(install mingw-w64, Debian's gcc-mingw-w64-x86-64, or set OMR_MINGW_CC)")


def cmd_simulate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omr_codegen.cosim import check_controller, master_of, sample_count, simulate
    from omr_codegen.fsutil import publish, stage_record
    from omr_codegen.metrics import run_indices
    from omr_codegen.openloop import is_open_loop
    from omr_codegen.report import check_run_record, run_csv, run_record
    from omr_codegen.scenarios import check_sampling, load_scenario

    if is_open_loop(args.scenario):
        return _simulate_open_loop(args)
    if args.controller is None:
        raise ConfigError("--controller", "<missing>", "pofc or rac (the scenario is closed-loop: only an open-loop "
                          "scenario runs without a controller)")
    check_controller(args.controller)  # before anything is built
    master_of(None, None, args.master)
    scenario = load_scenario(args.scenario)
    inputs = _Inputs(args)
    out = output_dir(args.out, "") if args.out is not None else None
    name = f"{scenario.name}_{args.controller}.csv"
    if out is not None and (TMP_MARK in name or len(name.encode()) > 255 or name.startswith(".omr-")):
        raise ConfigError("--scenario", args.scenario, "a file name that makes a plain CSV name (no '.omr-' "
                          "prefix or '.omr-tmp-', at most 255 bytes with the controller's name)")
    sample_count(scenario.duration, inputs.T_s)
    check_sampling(scenario, inputs.T_s)
    for line in scenario.warnings:
        _warn(line)
    record = run_record(scenario, args.controller, bool(args.payload and scenario.payload), inputs.robot,
                        args.robot or "<built-in robot.toml>", inputs.controller,
                        args.controller_config or "<built-in controller.toml>", inputs.precision)
    if out is not None and not args.force:  # a CSV of other inputs there is refused before the run
        check_run_record(out / name, stage_record(out, "simulate"), record)
    if args.fmus is None:  # the FMUs are built from the derivation: check its plant can be integrated first
        _check_plant(inputs, [scenario], args)
    headroom = _headroom(inputs, scenario, args.payload, args.allow_saturation)
    with scratch_directory("simulate") as scratch:
        fmus = _fmus_for(inputs, args, scratch)
        run = simulate(scenario, args.controller, fmus, payload=args.payload, master=args.master)
    windows = run_indices(run.data, scenario.all_windows())
    if out is not None:
        def about(previous: dict[str, Any] | None) -> dict[str, Any]:  # under the directory's lock
            if not args.force:
                check_run_record(out / name, previous, record)
            runs = previous.get("runs") if previous and isinstance(previous.get("runs"), dict) else {}
            return {"generator": f"{PROG} {__version__}", "runs": {**runs, name: record}}

        publish({name: run_csv(run)}, out, stage="simulate", force=args.force, prune=False, about=about)
    if args.json:
        _print_json({"scenario": scenario.name, "controller": args.controller,
                     "payload": bool(args.payload and scenario.payload), "headroom": headroom.as_dict(),
                     "windows": [w.as_dict() for w in windows]})
        return 0
    rows = [("window", "t (s)", "IAE_xy (m)", "IAE_theta (rad)", "MAE_xy (m)", "MAE_theta (rad)")]
    rows += [(w.name, f"{w.t_start:g}-{w.t_end:g}", f"{w.IAE_xy:.4f}", f"{w.IAE_theta:.4f}", f"{w.MAE_xy:.4f}",
              f"{w.MAE_theta:.4f}") for w in windows]
    print(f"{scenario.name}, {args.controller.upper()}, payload {'on' if args.payload and scenario.payload else 'off'}")
    print(_table(rows))
    if out is not None:
        print(f"wrote {Path(out) / name}")
    return 0


def _simulate_open_loop(args: argparse.Namespace) -> int:
    """``simulate`` of an open-loop scenario (:mod:`omr_codegen.openloop`): its voltages
    replayed on the plant FMU, the log ``identify --log`` reads written to
    ``--out DIR/NAME_log.csv``."""
    from pathlib import Path

    import numpy as np

    from omr_codegen.cosim import master_of
    from omr_codegen.fsutil import publish, stage_record
    from omr_codegen.openloop import load_open_loop, log_csv, run_open_loop
    from omr_codegen.report import check_run_record
    from omr_codegen.scenarios import check_plant_step

    if args.controller is not None:
        raise ConfigError("--controller", args.controller, "no --controller: the scenario is open-loop (voltages in)")
    master_of(None, None, args.master)
    scenario = load_open_loop(args.scenario)
    inputs = _Inputs(args)
    u_max = inputs.controller.u_max
    beyond = np.argwhere(np.abs(scenario.u) > u_max)
    if beyond.size:
        k, i = (int(v) for v in beyond[0])
        raise ConfigError(f"input.csv u{i + 1} at row {k + 2}", float(scenario.u[k, i]), f"|u| <= u_max = {u_max:g} V "
                          "(the driver clips there: the log would not hold the voltage applied)", scenario.where)
    if scenario.u.shape[1] != inputs.robot.wheel_count:
        raise ConfigError("input.csv", f"{scenario.u.shape[1]} voltage columns", f"{inputs.robot.wheel_count} (the "
                          "robot's motors)", scenario.where)
    out = output_dir(args.out, "") if args.out is not None else None
    name = f"{scenario.name}_log.csv"
    if out is not None and (TMP_MARK in name or len(name.encode()) > 255 or name.startswith(".omr-")):
        raise ConfigError("--scenario", args.scenario, "a file name that makes a plain CSV name (no '.omr-' prefix or "
                          "'.omr-tmp-', at most 255 bytes)")
    record = {"scenario": scenario.where, "scenario_sha256": scenario.digest(),
              "robot": args.robot or "<built-in robot.toml>", "robot_sha256": inputs.robot.digest(),
              "controller_config": args.controller_config or "<built-in controller.toml>",
              "controller_sha256": inputs.controller.digest(), "controller": "open-loop", "payload": False,
              "precision": inputs.precision}
    if out is not None and not args.force:
        check_run_record(out / name, stage_record(out, "simulate"), record)
    if args.fmus is None:
        from omr_codegen import cache

        robot_where = args.robot or "<built-in robot.toml>"
        cache.memo("plant-step", inputs._key(scenario=scenario.digest(), T_s=scenario.T_s),
                   lambda: check_plant_step(scenario, inputs.model, inputs.robot, scenario.T_s, robot_where))
    with scratch_directory("simulate") as scratch:
        fmus = _fmus_for(inputs, args, scratch)
        run = run_open_loop(scenario, fmus["omr_plant"], master=args.master)
    if out is not None:
        def about(previous: dict[str, Any] | None) -> dict[str, Any]:
            if not args.force:
                check_run_record(out / name, previous, record)
            runs = previous.get("runs") if previous and isinstance(previous.get("runs"), dict) else {}
            return {"generator": f"{PROG} {__version__}", "runs": {**runs, name: record}}

        publish({name: log_csv(run)}, out, stage="simulate", force=args.force, prune=False, about=about)
    extent = {"x": [float(run.pose[:, 0].min()), float(run.pose[:, 0].max())],
              "y": [float(run.pose[:, 1].min()), float(run.pose[:, 1].max())],
              "theta": [float(run.pose[:, 2].min()), float(run.pose[:, 2].max())]}
    if args.json:
        _print_json({"scenario": scenario.name, "controller": None, "kind": "open-loop", "samples": len(run.t),
                     "T_s": scenario.T_s, "extent": extent})
        return 0
    print(f"{scenario.name}, open loop: {len(run.t)} samples at T_s = {scenario.T_s:g} s; x {extent['x'][0]:.3f} .. "
          f"{extent['x'][1]:.3f} m, y {extent['y'][0]:.3f} .. {extent['y'][1]:.3f} m")
    if out is not None:
        print(f"wrote {Path(out) / name}")
    return 0


def _headroom(inputs: _Inputs, scenario, payload: bool, allow: bool):
    """The voltage ``scenario``'s reference needs on the robot: refused when beyond u_max
    (:class:`~omr_codegen.actuator.SaturationError`), or a warning with ``allow``."""
    from omr_codegen import cache
    from omr_codegen.actuator import check_headroom, required_voltages

    headroom = cache.memo("headroom", inputs._key(controller=True, resolved=inputs.controller.as_dict(),
                                                  scenario=scenario.digest(), payload=bool(payload)),
                          lambda: required_voltages(inputs.lowered, scenario, payload=payload))
    warning = check_headroom(headroom, allow, scenario.where)
    if warning:
        _warn(warning)
    return headroom


def cmd_report(args: argparse.Namespace, inputs: "_Inputs | None" = None, fmus: Any = None) -> int:
    from pathlib import Path

    from omr_codegen.certificate import certify_pipeline
    from omr_codegen.closedloop import CLOSED_LOOP_CHECKS
    from omr_codegen.emit import make_stamp, require_certificate
    from omr_codegen.fmu import compile_fmus
    from omr_codegen.passivity import Certificate
    from omr_codegen.report import DEFAULT_REPORT_DIR, load_studies, make_report

    def progress(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    import dataclasses

    from omr_codegen.design import bandwidth_matched_rac
    from omr_codegen.fsutil import check_outputs
    from omr_codegen.report import report_outputs, report_scenarios

    inputs = inputs or _Inputs(args)
    out = output_dir(args.out, DEFAULT_REPORT_DIR)
    studies = load_studies(getattr(args, "study", None) or [], inputs.robot)  # before anything is built
    check_outputs(report_outputs(studies), out, stage="report", force=args.force)
    scenarios = report_scenarios()
    _check_plant(inputs, scenarios, args, _REPORT_STEP)
    for scenario in scenarios:
        _headroom(inputs, scenario, True, args.allow_saturation)
    with scratch_directory("report") as scratch:
        fmus = fmus or _fmus_for(inputs, args, scratch)
        kd0 = inputs.lowered_for(inputs.controller.with_pofc(K_d=(0.0, 0.0, 0.0)))
        kd0_cert = inputs.certificate_of(kd0.controller, lambda: certify_pipeline(kd0, inputs.passivity))
        # the paper's K_d = 0 experiment: with nothing damping the sliding variable its linearised
        # loop is only marginally stable, which the report says; it is run, never emitted
        require_certificate(Certificate(tuple(c for c in kd0_cert.checks if c.name != CLOSED_LOOP_CHECKS[0])),
                            args.allow_uncertified)
        kd0_fmu = compile_fmus(kd0, make_stamp(inputs.robot, kd0.controller, kd0_cert, kd0.precision),
                               Path(scratch) / "kd0",
                               only=("omr_pofc",))["omr_pofc"]
        matched = inputs.lowered_for(dataclasses.replace(inputs.controller,
                                                         rac=bandwidth_matched_rac(inputs.controller.pofc.Lambda)))
        matched_cert = inputs.certificate_of(matched.controller, lambda: certify_pipeline(matched, inputs.passivity))
        require_certificate(matched_cert, args.allow_uncertified)
        matched_fmu = compile_fmus(matched, make_stamp(inputs.robot, matched.controller, matched_cert,
                                                       matched.precision), Path(scratch) / "rac_matched",
                                   only=("omr_rac",))["omr_rac"]
        result = make_report(inputs.model, inputs.robot, inputs.controller, fmus, kd0_fmu, matched_fmu, out,
                             force=args.force, progress=progress, studies=studies,
                             kd0_loop=kd0_cert.closed_loop)
    embedded = f"; {len(studies)} stud{'y' if len(studies) == 1 else 'ies'} embedded" if studies else ""
    print(f"wrote {result.root / 'report.md'} ({len(result.files)} files{embedded})")
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    """Run a study file's co-simulations (Dask), stream them to Parquet, publish the analysis."""
    from omr_codegen.study import DEFAULT_STUDY_DIR, console_lines, load_study, run_study

    if args.workers is not None and args.scheduler is not None:
        raise ConfigError("--workers", args.workers, "no --workers with --scheduler (the cluster has its own)")
    workers = None
    if args.workers is not None:
        workers = _bounded_int("--workers", args.workers, 1024, minimum=0,
                               note=" (0: in this process, without Dask)")
    if args.scheduler is not None and not args.scheduler.strip():
        raise ConfigError("--scheduler", args.scheduler, "a scheduler address such as tcp://HOST:8786")
    spec = load_study(args.file)
    for line in spec.scenario.warnings:
        _warn(line)
    if spec.identified is not None:
        from omr_codegen.study.design import designed

        redrawn = designed(spec)[1]
        if redrawn:
            _warn(f"{len(redrawn)} of the {spec.samples} draws from the identified covariance were not physical "
                  f"and were drawn again (sample {redrawn[0][0]}: {', '.join(redrawn[0][1])}"
                  f"{'; summary.md lists the rest' if len(redrawn) > 1 else ''})")
    out = output_dir(args.out, DEFAULT_STUDY_DIR)
    result = run_study(spec, out, workers=workers, scheduler=args.scheduler, resume=args.resume,
                       force=args.force, allow_uncertified=args.allow_uncertified)
    print(f"study {result.digest[:12]}: {spec.samples} samples ({result.ran} run now, {result.resumed} kept from "
          f"before) in {result.wall_time:.1f} s")
    for line in console_lines(result.summary):
        print(line)
    print(f"wrote {result.root / 'summary.md'} ({len(result.files)} files)")
    return 0


def _size(n: int) -> str:
    for unit, shift in (("GiB", 30), ("MiB", 20), ("KiB", 10)):
        if n >= 1 << shift:
            return f"{n / (1 << shift):.1f} {unit}"
    return f"{n} B"


def cmd_cache(args: argparse.Namespace) -> int:
    """``cache info``: where the cache is, its entries by kind and its size; ``cache
    clear``: remove every entry."""
    from omr_codegen import cache

    if args.action == "clear":
        removed = cache.clear()
        print(f"removed {removed} entr{'y' if removed == 1 else 'ies'} from {cache.cache_root()}")
        return 0
    found = cache.info()
    if args.json:
        _print_json({"directory": str(found.root), "entries": found.count, "bytes": found.total,
                     "limit_bytes": found.limit,
                     "kinds": {k: {"entries": n, "bytes": b} for k, (n, b) in found.kinds.items()}})
        return 0
    where = f" (${cache.CACHE_ENV})" if os.environ.get(cache.CACHE_ENV) is not None else ""
    print(f"directory: {found.root}{where}")
    print(f"size: {_size(found.total)} in {found.count} entr{'y' if found.count == 1 else 'ies'} "
          f"(bound {_size(found.limit)}, least recently used removed first; ${cache.LIMIT_ENV} sets it)")
    if found.kinds:
        rows = [("kind", "entries", "size")]
        rows += [(kind, str(n), _size(b)) for kind, (n, b) in found.kinds.items()]
        print(_table(rows))
    return 0


def cmd_all(args: argparse.Namespace) -> int:
    """The whole pipeline on the given (default: built-in) robot, a line per stage.

    ``--out DIR`` (default: the working directory) receives ``generated/``,
    ``build/controller/``, ``build/fmu/`` and ``report/``; each stage takes the
    previous stage's product (the certificate, the generated tree, the FMUs).
    """
    import contextlib
    import io
    from pathlib import Path

    from omr_codegen.fmu import fmu_specs
    from omr_codegen.fsutil import check_outputs
    from omr_codegen.report import report_outputs
    from omr_codegen.scenarios import load_scenario

    root = output_dir(args.out, ".")
    inputs = _Inputs(args)
    # Before any stage runs, the outputs whose names are known without rendering them:
    # a user's report/report.md must not cost the whole pipeline first.
    for sub, stage, names in (("build/controller", "compile", COMPILE_OUTPUTS),
                              ("build/fmu", "fmu", [f"{s.identifier}.fmu" for s in fmu_specs(
                                  inputs.robot, inputs.controller, inputs.precision)]),
                              ("report", "report", report_outputs())):
        check_outputs(names, root / sub, stage=stage, force=args.force)
    built: dict[str, Any] = {}

    def fmu_stage() -> int:
        from omr_codegen.fmu import build_fmus

        result = build_fmus(inputs.lowered_later, inputs.certificate, root / "build" / "fmu", force=args.force,
                            allow_uncertified=args.allow_uncertified)
        _warn_platforms(result)
        built.update(result.fmus)
        return 0

    def verify_stage() -> int:
        return 0 if inputs.certificate.holds or args.allow_uncertified else 1

    ns = lambda **kw: argparse.Namespace(**{**vars(args), "json": False, **kw})  # noqa: E731
    stages: list[tuple[str, Callable[[], int]]] = [
        ("derive", lambda: _check_plant(inputs, [load_scenario("circle"), load_scenario("lemniscate")], args,
                                        _REPORT_STEP) or 0),
        ("verify", verify_stage),
        ("generate", lambda: cmd_generate(ns(out=str(root / "generated")), inputs)),
        ("compile", lambda: cmd_compile(ns(generated=str(root / "generated"), out=str(root / "build" / "controller")))),
        ("fmu", fmu_stage),
        ("report", lambda: cmd_report(ns(out=str(root / "report"), fmus=None), inputs, dict(built))),
    ]
    for name, run in stages:
        start = time.perf_counter()
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            rc = run()
        if name == "verify" and rc:
            sys.stdout.write("".join(f"  FAILS: {c.name}: {c.detail}\n" for c in inputs.certificate.failures))
        print(f"{name:<10} {'ok' if rc == 0 else f'FAILED ({rc})'}  {time.perf_counter() - start:6.2f} s", flush=True)
        if rc:
            return rc
    print(f"outputs under {Path(root).resolve()}: generated/, build/controller/, build/fmu/, report/")
    return 0


# --------------------------------------------------------------------------- #
# Parser
# --------------------------------------------------------------------------- #


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="From an omnidirectional robot's physics to a certified "
                     "POFC controller in C and FMUs: one verb per pipeline stage. Exit status: 0 success, "
                     "1 a certificate check fails, 2 bad input, 3 a build or co-simulation failure.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def robot_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--robot", metavar="FILE", help="robot TOML file (default: the paper's prototype)")

    def controller_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--controller-config", metavar="FILE", help="controller TOML file (default: the paper's gains)")

    def out_opt(p: argparse.ArgumentParser, default: str) -> None:
        p.add_argument("--out", metavar="DIR", help=f"output directory (default: {default}); the tool replaces "
                       "only files it wrote there")
        p.add_argument("--force", action="store_true", help="overwrite files in the output directory that "
                       "the tool did not write")

    def gate_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--allow-uncertified", action="store_true",
                       help="emit even when the certificate fails (for experiments)")

    def saturation_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--allow-saturation", action="store_true",
                       help="run a reference that needs more than u_max (checked before any run: the voltage the "
                       "robot needs to follow it) with a warning, instead of refusing it")

    def precision_opt(p: argparse.ArgumentParser, what: str) -> None:
        from omr_codegen.precision import PRECISIONS

        p.add_argument("--precision", choices=tuple(PRECISIONS), default="double",
                       help=f"real type of the controller C {what} (default: double; single: float throughout)")

    def cache_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--no-cache", action="store_true", help="neither read nor fill the cache of derived models, "
                       "certificates and built FMUs (`omr-codegen cache info` says where it is)")

    def fmus_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--fmus", metavar="DIR", help="use the FMUs `omr-codegen fmu` built in DIR (checked to "
                       "match these inputs) instead of building them afresh")

    p = sub.add_parser("robot", help="print the robot spec (TOML) to copy and edit")
    robot_opt(p)
    p.add_argument("--example", metavar="NAME", help="print a built-in robot to start from: paper (the default), "
                   "ssl (a RoboCup Small Size four-wheel omni robot) or mecanum (a four-wheel mecanum base)")
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("schema", help="print the JSON Schema (draft 2020-12) of a file kind, for editors and "
                       "checkers: a subset of what the loader checks")
    p.add_argument("kind", metavar="KIND", help="robot, controller, scenario or study")
    p.set_defaults(func=cmd_schema)

    p = sub.add_parser("derive", help="derive eq. 1 (M, C, D, B) from first principles")
    robot_opt(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    cache_opt(p)
    p.set_defaults(func=cmd_derive)

    p = sub.add_parser("verify", help="the certificate: passivity, the observer polynomial, numerical health")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    precision_opt(p, "whose numerical health is checked")
    cache_opt(p)
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("gains", help="GPI observer gains for an order and a pole location; with --design, every "
                       "POFC and RAC gain designed from the robot's model")
    p.add_argument("--order", metavar="P", help="observer order p, 1 to 8 (without --design)")
    p.add_argument("--omega", metavar="W", help="pole location omega > 0 (rad/s; without --design)")
    p.add_argument("--design", action="store_true", help="design the controller file for --robot: input gain, "
                   "observer order and bandwidths, K_d and a bandwidth-matched RAC, each with its reason")
    robot_opt(p)
    p.add_argument("--controller-config", metavar="FILE", help="with --design: the file whose T_s and u_max to "
                   "keep (default: the built-in one's)")
    p.add_argument("--out", metavar="DIR", help="with --design: write DIR/controller.toml instead of printing it")
    p.add_argument("--force", action="store_true", help="overwrite a controller.toml there that the tool did "
                   "not write")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    cache_opt(p)
    p.set_defaults(func=cmd_gains)

    p = sub.add_parser("identify", help="identify the robot from a log of its motor voltages and encoder angles: "
                       "eq. 1's identifiable combinations, each value's 95 % interval, what the log cannot see")
    p.add_argument("--robot", metavar="NOMINAL", required=True, help="the nominal robot file to start from (its "
                   "wheel geometry is taken as known)")
    p.add_argument("--log", metavar="LOG.csv", help="CSV with t (s), u1..uN (V, held between rows), "
                   "phi1..phiN (rad, motor-shaft angles), optionally x, y, theta (required unless "
                   "--design-experiment)")
    p.add_argument("--controller-config", metavar="FILE", help="the controller file whose u_max the drivers clip "
                   "at (default: the built-in one's)")
    p.add_argument("--fix", metavar="KEY=VALUE", action="append", help="pin a measured parameter (a weighed m, a "
                   "measured R_a); repeatable")
    p.add_argument("--out", metavar="DIR", help="write DIR/robot.toml instead of printing it, and DIR/identified.json "
                   "(the estimates and their covariance, for a study's [uncertainty] identified); with "
                   "--design-experiment: DIR/experiment.csv and DIR/experiment.toml. The tool replaces only files it "
                   "wrote there")
    p.add_argument("--force", action="store_true", help="overwrite files there that the tool did not write")
    p.add_argument("--design-experiment", action="store_true", help="instead of identifying, design the experiment "
                   "whose log determines the model: a multisine within u_max over the robot's own channel poles, "
                   "written to --out DIR as experiment.csv (t, u1..uN, for firmware) and experiment.toml (an "
                   "open-loop scenario `simulate` runs)")
    p.add_argument("--duration", metavar="S", help="with --design-experiment: the experiment's length, s")
    p.add_argument("--arena", metavar="WxH", help="with --design-experiment: the floor the robot must stay on, "
                   "metres, starting at its centre (default 4x4)")
    p.add_argument("--json", action="store_true", help="machine-readable output (the robot file as robot_toml)")
    p.set_defaults(func=cmd_identify)

    p = sub.add_parser("generate", help="emit the POFC and RAC controller C and the FMU sources")
    robot_opt(p)
    controller_opt(p)
    out_opt(p, "generated/")
    gate_opt(p)
    precision_opt(p, "emitted")
    cache_opt(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("compile", help="build the generated controller C (static library + example)")
    p.add_argument("--generated", metavar="DIR", help="the generated tree to build (default: generated/)")
    out_opt(p, DEFAULT_BUILD)
    p.set_defaults(func=cmd_compile)

    p = sub.add_parser("fmu", help="build the plant, POFC and RAC FMUs (FMI 2.0 Co-Simulation; --fmi 3, --kind me)")
    robot_opt(p)
    controller_opt(p)
    out_opt(p, "build/fmu/")
    gate_opt(p)
    precision_opt(p, "inside the controller FMUs (the plant is always double)")
    p.add_argument("--fmi", default="2", metavar="2|3", help="the FMI version (default: 2, FMI 2.0; 3: FMI 3.0)")
    p.add_argument("--kind", default="cs", metavar="cs|me", help="Co-Simulation FMUs of all three (cs, the "
                   "default) or the Model Exchange plant alone (me)")
    cache_opt(p)
    p.set_defaults(func=cmd_fmu)

    p = sub.add_parser("simulate", help="co-simulate one scenario with one controller through the FMUs")
    p.add_argument("--scenario", required=True, metavar="NAME|FILE", help="circle, lemniscate, or a TOML file")
    p.add_argument("--controller", metavar="pofc|rac", help="the controller FMU to use (required, except for an "
                   "open-loop scenario: kind = \"open-loop\", voltages in, whose log `identify --log` reads)")
    p.add_argument("--payload", action=argparse.BooleanOptionalAction, default=True,
                   help="add the scenario's payload (default: yes)")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--out", metavar="DIR", help="write the recorded signals as SCENARIO_CONTROLLER.csv into DIR "
                   "(other files there are kept)")
    p.add_argument("--force", action="store_true", help="overwrite a CSV there that the tool did not write")
    fmus_opt(p)
    gate_opt(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    precision_opt(p, "inside the controller FMU")
    saturation_opt(p)
    p.add_argument("--master", default="native", metavar="native|fmpy",
                   help="the co-simulation master: native (C through the FMI C API, the default: the same bits as "
                   "FMPy's, several times faster) or fmpy (FMPy's, the reference)")
    cache_opt(p)
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("report", help="reproduce the paper's Tables 2 and 3 and Figs. 4, 6, 7 as one report")
    robot_opt(p)
    controller_opt(p)
    out_opt(p, "report/")
    fmus_opt(p)
    gate_opt(p)
    p.add_argument("--study", action="append", metavar="DIR", help="embed the finished study in DIR (the --out of "
                   "`omr-codegen study`, of this robot): its headline figures, parameters and plots; repeatable")
    saturation_opt(p)
    cache_opt(p)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("study", help="a robustness study: many co-simulations over uncertain robots, on Dask")
    p.add_argument("file", metavar="FILE", help="the study file (TOML; see src/omr_codegen/data/studies/)")
    out_opt(p, "study/")
    p.add_argument("--workers", metavar="N", help="processes of the local Dask cluster (default: one per core; "
                   "0: in this process, without Dask)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on an existing Dask cluster (e.g. tcp://host:8786) "
                   "instead of a local one")
    p.add_argument("--resume", action="store_true", help="complete an interrupted study in --out: keep its "
                   "finished samples, run the rest")
    gate_opt(p)
    cache_opt(p)
    p.set_defaults(func=cmd_study)

    p = sub.add_parser("all", help="run the whole pipeline on the robot, a line per stage")
    robot_opt(p)
    controller_opt(p)
    out_opt(p, "the working directory: generated/, build/controller/, build/fmu/, report/ under it")
    gate_opt(p)
    saturation_opt(p)
    cache_opt(p)
    p.set_defaults(func=cmd_all)

    p = sub.add_parser("cache", help="the cache of derived models, certificates and built FMUs: where it is and "
                       "its size (info), or empty it (clear)")
    p.add_argument("action", choices=("info", "clear"), help="info: the directory, entries and size; clear: remove "
                   "every entry")
    p.add_argument("--json", action="store_true", help="machine-readable output (info)")
    p.set_defaults(func=cmd_cache)
    return parser


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _one_line(text: str) -> str:
    """``text`` with every control, format and line-separator character escaped
    (``\\n``, ``\\x1b``, ``\\u202e``): an error line naming a hostile key, value or path
    stays one line and cannot restyle the terminal."""
    import unicodedata

    def shown(ch: str) -> str:
        if unicodedata.category(ch) not in ("Cc", "Cf", "Zl", "Zp"):
            return ch
        code = ord(ch)
        return repr(ch)[1:-1] if code < 0x100 else f"\\u{code:04x}" if code < 0x10000 else f"\\U{code:08x}"

    return "".join(map(shown, text))


def _os_error_line(exc: OSError) -> str:
    what = exc.strerror or exc.__class__.__name__
    if exc.filename is None:  # a write to stdout (`> /dev/full`) is the only unnamed one
        return f"writing the output: {what}"
    other = f" -> {exc.filename2}" if exc.filename2 is not None else ""
    return f"{exc.filename}{other}: {what}"


def _stdout_closed() -> int:
    """The reader of stdout went away (``| head``): end quietly, as SIGPIPE would."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 128 + signal.SIGPIPE


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (see :mod:`omr_codegen.errors`)."""
    if sys.stdout is None:  # started with stdout closed (`>&-`): output goes nowhere
        sys.stdout = open(os.devnull, "w")
    if sys.stderr is None:
        sys.stderr = open(os.devnull, "w")
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        try:
            args = build_parser().parse_args(argv)
            from omr_codegen import cache

            with cache.use(not getattr(args, "no_cache", False), _warn):
                status = args.func(args)
            sys.stdout.flush()
            return status
        except OmrError as exc:
            print(f"{PROG}: error: {_one_line(exc.line())}", file=sys.stderr)
            return exc.exit_status
        except BrokenPipeError:
            return _stdout_closed()
        except OSError as exc:
            print(f"{PROG}: error: {_one_line(_os_error_line(exc))}", file=sys.stderr)
            return 2
        except RecursionError:
            print(f"{PROG}: error: input nested too deeply", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print(f"{PROG}: interrupted (no output file was left partial)", file=sys.stderr)
            return 130
    except BrokenPipeError:  # stderr closed too
        return _stdout_closed()
    finally:
        signal.signal(signal.SIGTERM, previous)
