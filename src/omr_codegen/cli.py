"""The ``omr-codegen`` command line: one verb per pipeline stage.

User errors (a bad file, key, value or option) print one line naming the field,
its value and what was expected, and exit with status 2; never a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from typing import Any, Callable, Sequence

from omr_codegen import __version__
from omr_codegen.errors import ConfigError, OmrError, UsageError

PROG = "omr-codegen"


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (no usage dump), exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise UsageError(message, self.prog)


def _positive_float(name: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ConfigError(name, text, "a finite number > 0") from None
    if not math.isfinite(value) or value <= 0:
        raise ConfigError(name, text, "a finite number > 0")
    return value


def _positive_int(name: str, text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ConfigError(name, text, "an integer >= 1") from None
    if value < 1:
        raise ConfigError(name, text, "an integer >= 1")
    return value


def _print_json(obj: Any) -> None:
    print(json.dumps(obj, indent=2))


def _table(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    return "\n".join("  ".join(cell.ljust(w) for cell, w in zip(row, widths)).rstrip() for row in rows)


# --------------------------------------------------------------------------- #
# Verbs
# --------------------------------------------------------------------------- #


def cmd_robot(args: argparse.Namespace) -> int:
    from omr_codegen.spec import robot_text

    sys.stdout.write(robot_text(args.robot))
    return 0


def cmd_derive(args: argparse.Namespace) -> int:
    import sympy as sp

    from omr_codegen.model import derive, numeric_matrices
    from omr_codegen.spec import load_robot

    robot = load_robot(args.robot)
    model = derive()
    mats = model.matrices()
    if args.json:
        out: dict[str, Any] = {name: [[sp.sstr(e) for e in row] for row in mat.tolist()] for name, mat in mats.items()}
        out["p0"], out["p1"], out["p2"] = (sp.sstr(model.p0), sp.sstr(model.p1), sp.sstr(model.p2))
        out["symbols"] = {"q": ["x", "y", "theta"], "dq": ["dx", "dy", "dtheta"], "parameters": list(robot.as_dict())}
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


def _full_certificate(args: argparse.Namespace):
    from omr_codegen.model import derive
    from omr_codegen.observer import verify_observer
    from omr_codegen.passivity import certify
    from omr_codegen.spec import load_controller, load_robot

    robot = load_robot(args.robot)
    controller = load_controller(args.controller_config)
    cert = certify(derive(), robot)
    for channel, omega in zip(("x", "y", "theta"), controller.pofc.omega_o):
        cert = cert + verify_observer(controller.pofc.order, omega, channel=channel)
    return cert


def cmd_verify(args: argparse.Namespace) -> int:
    cert = _full_certificate(args)
    if args.json:
        _print_json(cert.as_dict())
    else:
        rows = [("check", "holds", "detail")]
        rows += [(c.name, "yes" if c.holds else "NO", c.detail) for c in cert.checks]
        print(_table(rows))
        print(f"\n{len(cert.checks) - len(cert.failures)} of {len(cert.checks)} checks hold")
    return 0 if cert.holds else 1


def cmd_gains(args: argparse.Namespace) -> int:
    import sympy as sp

    from omr_codegen.observer import observer_gains, verify_observer

    order = _positive_int("--order", args.order)
    omega = _positive_float("--omega", args.omega)
    gains = observer_gains(order, omega)
    cert = verify_observer(order, omega)
    s = sp.Symbol("s")
    poly = s ** (order + 2) + sum(g * s**i for i, g in enumerate(gains))
    if args.json:
        _print_json({
            "order": order, "omega": omega, "lambda": [float(g) for g in gains],
            "polynomial": sp.sstr(poly), "holds": cert.holds, "checks": [c.as_dict() for c in cert.checks],
        })
    else:
        rows = [("gain", "value", "binomial form")]
        rows += [(f"lambda_{i}", f"{float(g):.10g}", f"C({order + 2},{i}) omega^{order + 2 - i}")
                 for i, g in enumerate(gains)]
        print(_table(rows))
        print(f"\neta(s) = {sp.sstr(poly)} = (s + {omega:g})^{order + 2}")
        for c in cert.checks:
            print(f"{'holds' if c.holds else 'FAILS'}: {c.name}: {c.detail}")
    return 0 if cert.holds else 1


def cmd_generate(args: argparse.Namespace) -> int:
    from omr_codegen.emit import DEFAULT_OUT, generate
    from omr_codegen.spec import load_controller, load_robot

    robot = load_robot(args.robot)
    controller = load_controller(args.controller_config)
    paths = generate(robot, controller, args.out or DEFAULT_OUT)
    print(f"wrote {len(paths.files)} files to {paths.root} (inputs sha256 {paths.inputs_sha256[:12]})")
    for name in paths.files:
        print(f"  {name}")
    return 0


def cmd_compile(args: argparse.Namespace) -> int:
    """Build the generated controller library and example with the generated Makefile."""
    import subprocess
    from pathlib import Path

    from omr_codegen.emit import DEFAULT_OUT

    src = Path(args.out or DEFAULT_OUT) / "controller"
    if not (src / "Makefile").is_file():
        raise ConfigError("--out", str(src.parent), "a generated tree (run `omr-codegen generate` first)")
    build = Path(args.build or "build/controller").resolve()
    proc = subprocess.run(["make", "-s", "-C", str(src), f"O={build}"], capture_output=True, text=True)
    sys.stdout.write(proc.stdout)
    sys.stderr.write(proc.stderr)
    if proc.returncode == 0:
        print(f"built {build / 'libomr_controller.a'} and {build / 'example'}")
    return 1 if proc.returncode else 0


def cmd_fmu(args: argparse.Namespace) -> int:
    from omr_codegen.fmu import DEFAULT_FMU_DIR, build_fmus
    from omr_codegen.spec import load_controller, load_robot

    built = build_fmus(load_robot(args.robot), load_controller(args.controller_config),
                       getattr(args, "fmu_out", None) or DEFAULT_FMU_DIR)
    for path in built.fmus.values():
        print(f"built {path}")
    return 0


def cmd_simulate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from omr_codegen.cosim import check_controller, simulate
    from omr_codegen.fmu import DEFAULT_FMU_DIR, build_fmus
    from omr_codegen.fsutil import staged_directory
    from omr_codegen.metrics import run_indices
    from omr_codegen.report import write_run_csv
    from omr_codegen.scenarios import load_scenario
    from omr_codegen.spec import load_controller, load_robot

    check_controller(args.controller)  # before the FMUs are built
    scenario = load_scenario(args.scenario)
    robot, controller = load_robot(args.robot), load_controller(args.controller_config)
    fmus = build_fmus(robot, controller, DEFAULT_FMU_DIR, reuse=True).fmus
    run = simulate(scenario, args.controller, fmus, payload=args.payload)
    windows = run_indices(run.data, scenario.all_windows())
    if args.out:
        with staged_directory(args.out) as tmp:
            write_run_csv(run, tmp / f"{scenario.name}_{args.controller}.csv")
    if args.json:
        _print_json({"scenario": scenario.name, "controller": args.controller,
                     "payload": bool(args.payload and scenario.payload),
                     "windows": [w.as_dict() for w in windows]})
        return 0
    rows = [("window", "t (s)", "IAE_xy (m)", "IAE_theta (rad)", "MAE_xy (m)", "MAE_theta (rad)")]
    rows += [(w.name, f"{w.t_start:g}-{w.t_end:g}", f"{w.IAE_xy:.4f}", f"{w.IAE_theta:.4f}", f"{w.MAE_xy:.4f}",
              f"{w.MAE_theta:.4f}") for w in windows]
    print(f"{scenario.name}, {args.controller.upper()}, payload {'on' if args.payload and scenario.payload else 'off'}")
    print(_table(rows))
    if args.out:
        print(f"wrote {Path(args.out) / f'{scenario.name}_{args.controller}.csv'}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    from omr_codegen.report import DEFAULT_REPORT_DIR, make_report
    from omr_codegen.spec import load_controller, load_robot

    def progress(line: str) -> None:
        print(f"  {line}", file=sys.stderr, flush=True)

    result = make_report(load_robot(args.robot), load_controller(args.controller_config),
                         getattr(args, "report_out", None) or DEFAULT_REPORT_DIR, progress)
    print(f"wrote {result.root / 'report.md'} ({len(result.files)} files)")
    return 0


def cmd_all(args: argparse.Namespace) -> int:
    """The whole pipeline on the given (default: built-in) robot, a line per stage."""
    stages: list[tuple[str, Callable[[], int]]] = [
        ("derive", lambda: _quiet(cmd_derive, args)),
        ("verify", lambda: _quiet(cmd_verify, args)),
        ("generate", lambda: _quiet(cmd_generate, args)),
        ("compile", lambda: _quiet(cmd_compile, args)),
        ("fmu", lambda: _quiet(cmd_fmu, args)),
        ("report", lambda: _quiet(cmd_report, args)),
    ]
    for name, run in stages:
        start = time.perf_counter()
        rc = run()
        print(f"{name:<10} {'ok' if rc == 0 else f'FAILED ({rc})'}  {time.perf_counter() - start:6.2f} s", flush=True)
        if rc:
            return rc
    return 0


def _quiet(cmd: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        ns = argparse.Namespace(**{**vars(args), "json": False})
        rc = cmd(ns)
    if rc:
        sys.stdout.write(buf.getvalue())
    return rc


# --------------------------------------------------------------------------- #
# Parser
# --------------------------------------------------------------------------- #


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="From a three-wheeled omnidirectional robot's physics to a verified "
                     "POFC controller in C and FMUs: one verb per pipeline stage.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    def robot_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--robot", metavar="FILE", help="robot TOML file (default: the paper's prototype)")

    def controller_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--controller-config", metavar="FILE", help="controller TOML file (default: the paper's gains)")

    p = sub.add_parser("robot", help="print the robot spec (TOML) to copy and edit")
    robot_opt(p)
    p.set_defaults(func=cmd_robot)

    p = sub.add_parser("derive", help="derive eq. 1 (M, C, D, B) from first principles")
    robot_opt(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_derive)

    p = sub.add_parser("verify", help="certify the passivity properties and the observer polynomial")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_verify)

    p = sub.add_parser("gains", help="GPI observer gains for an order and a pole location")
    p.add_argument("--order", required=True, metavar="P", help="observer order p >= 1")
    p.add_argument("--omega", required=True, metavar="W", help="pole location omega > 0 (rad/s)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_gains)

    def out_opt(p: argparse.ArgumentParser) -> None:
        p.add_argument("--out", metavar="DIR", help="generated tree (default: generated/)")

    p = sub.add_parser("generate", help="emit the POFC and RAC controller C into the generated tree")
    robot_opt(p)
    controller_opt(p)
    out_opt(p)
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("compile", help="build the generated controller C (static library + example)")
    out_opt(p)
    p.add_argument("--build", metavar="DIR", help="build directory (default: build/controller)")
    p.set_defaults(func=cmd_compile)

    p = sub.add_parser("fmu", help="build the plant, POFC and RAC FMUs (FMI 2.0 Co-Simulation)")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--out", dest="fmu_out", metavar="DIR", help="where the .fmu files go (default: build/fmu)")
    p.set_defaults(func=cmd_fmu)

    p = sub.add_parser("simulate", help="co-simulate one scenario with one controller through the FMUs")
    p.add_argument("--scenario", required=True, metavar="NAME|FILE", help="circle, lemniscate, or a TOML file")
    p.add_argument("--controller", required=True, metavar="pofc|rac", help="the controller FMU to use")
    p.add_argument("--payload", action=argparse.BooleanOptionalAction, default=True,
                   help="add the scenario's payload (default: yes)")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--out", metavar="DIR", help="write the recorded signals as CSV into DIR")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("report", help="reproduce the paper's Tables 2 and 3 and Figs. 4, 6, 7 as one report")
    robot_opt(p)
    controller_opt(p)
    p.add_argument("--out", dest="report_out", metavar="DIR", help="report directory (default: report/)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("all", help="run the whole pipeline on the robot, a line per stage")
    robot_opt(p)
    controller_opt(p)
    out_opt(p)
    p.add_argument("--build", metavar="DIR", help="build directory (default: build/controller)")
    p.set_defaults(func=cmd_all)
    return parser


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status."""
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except OmrError as exc:
        print(f"{PROG}: error: {exc.line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted; outputs left as they were", file=sys.stderr)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
