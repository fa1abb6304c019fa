"""Emit the generated tree: the Jinja2-rendered C API, each CasADi kernel static inside it.

:func:`generate` renders everything into a temporary directory and moves it into
place only when complete (see :mod:`omr_codegen.fsutil`). Output is deterministic:
no dates, no random identifiers; every file opens with a provenance header naming
the generator, the template and the hash of the inputs.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from omr_codegen import __version__
from omr_codegen.certificate import Certificate
from omr_codegen.errors import BuildError, CertificateError, ConfigError
from omr_codegen.fsutil import publish, read_tree, scratch_directory, write_text
from omr_codegen import precision as precisions
from omr_codegen.spec import ControllerSpec, RobotSpec, inputs_digest

if TYPE_CHECKING:  # CasADi, Jinja2 and the lowering are imported where the C is made: a
    # stamp (of FMUs from the cache) needs none of them, nor SymPy
    import casadi as ca
    import jinja2

    from omr_codegen.lower import Lowered

#: The version of the generated C API: 2 since the controllers take and return N
#: motor voltages (``OMR_POFC_NU``, ``OMR_RAC_NU``); 1 had three.
API_VERSION = 2

#: The templates, shipped inside the package (so a wheel can generate); override
#: with OMR_CODEGEN_TEMPLATES.
TEMPLATES = Path(os.environ.get("OMR_CODEGEN_TEMPLATES", Path(__file__).resolve().parent / "templates"))

#: Where `generate` writes by default, relative to the working directory.
DEFAULT_OUT = Path("generated")


@dataclass(frozen=True)
class GeneratedPaths:
    """What :func:`generate` wrote: the root and the files under it (relative, sorted)."""

    root: Path
    files: tuple[str, ...]
    inputs_sha256: str


def environment() -> jinja2.Environment:
    """The Jinja2 environment: strict, whitespace-controlled, trailing newline kept."""
    import jinja2

    if not TEMPLATES.is_dir():
        raise ConfigError("templates", str(TEMPLATES), "the templates/ directory of the omr_codegen package")
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATES)),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )


@dataclass(frozen=True)
class Stamp:
    """What every generated file records: the build digest and the certificate.

    ``digest`` covers everything that shapes the output (see :func:`build_digest`);
    ``str(stamp)`` is that digest, so it can stand wherever a digest string is hashed.
    """

    digest: str
    certificate_sha256: str
    certificate_summary: str
    precision: str = "double"
    closed_loop: str = ""

    def __str__(self) -> str:
        return self.digest


def templates_digest() -> str:
    """SHA-256 over every template file (relative name and bytes, in sorted order)."""
    h = hashlib.sha256()
    for path in sorted(p for p in TEMPLATES.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(TEMPLATES)).encode() + b"\0")
        h.update(path.read_bytes())
    return h.hexdigest()


#: The generator's modules whose code shapes the generated files (the derivation, the
#: lowering, the emitters, the specs they read); their bytes enter the build digest, so
#: a changed generator never passes for the one that wrote a tree.
SHAPING_MODULES = ("spec.py", "model.py", "observer.py", "lower.py", "precision.py", "emit.py", "scenarios.py",
                   "fmu/spec.py", "fmu/render.py", "fmu/compiler.py", "fmu/archive.py")


def generator_digest() -> str:
    """SHA-256 over the :data:`SHAPING_MODULES` (relative name and bytes)."""
    h = hashlib.sha256()
    package = Path(__file__).resolve().parent
    for name in SHAPING_MODULES:
        h.update(name.encode() + b"\0")
        h.update((package / name).read_bytes())
    return h.hexdigest()


@lru_cache(maxsize=None)
def library_version(name: str) -> str:
    """The installed version of the library ``name`` (``casadi``, ``sympy``), as its
    distribution records it: the module's own ``__version__``, read without importing it."""
    from importlib.metadata import version

    return version(name)


def build_digest(robot: RobotSpec, controller: ControllerSpec, precision: str = "double") -> str:
    """The digest of everything that shapes generated files: the robot and controller
    specs, the precision of the C, every template, the generator's own code
    (:func:`generator_digest`), and the versions of omr_codegen, CasADi and SymPy."""
    blob = json.dumps({"inputs": inputs_digest(robot, controller), "templates": templates_digest(),
                       "code": generator_digest(),
                       "precision": precisions.get(precision).name,
                       "generator": __version__, "casadi": library_version("casadi"),
                       "sympy": library_version("sympy")},
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()


def make_stamp(robot: RobotSpec, controller: ControllerSpec, certificate: Certificate,
               precision: str = "double") -> Stamp:
    """The :class:`Stamp` for these inputs, their certificate (of that precision) and
    the precision of the C."""
    loop = certificate.closed_loop.summary() if certificate.closed_loop is not None else ""
    return Stamp(build_digest(robot, controller, precision), certificate.digest(), certificate.summary(),
                 precisions.get(precision).name, loop)


def provenance(template: str, digest: "Stamp | str") -> list[str]:
    """The header lines every generated file opens with."""
    lines = [
        f"Generated by omr_codegen {__version__} (CasADi {library_version('casadi')}, "
        f"SymPy {library_version('sympy')}).",
        f"Template: {template}",
        f"Inputs (robot, controller, templates, generator) sha256: {digest}",
    ]
    if isinstance(digest, Stamp):
        lines.append(f"Certificate sha256: {digest.certificate_sha256}: {digest.certificate_summary}")
        if digest.closed_loop:
            lines.append(f"Closed loop (linearised): {digest.closed_loop}")
    lines.append("Do not edit: regenerate with `omr-codegen generate` (`make regenerate`).")
    return lines


def c_comment(lines: list[str]) -> str:
    return "/*\n" + "".join(f" * {line}\n" for line in lines) + " */\n"


def kernel_header(fn: ca.Function, digest: str) -> str:
    """``<name>.h`` for ``fn``: its :func:`static_kernel` code in ``double``, with
    ``<name>_SZ_ARG`` .. ``<name>_SZ_W`` and each output's length
    ``<name>_LEN_<output>``, provenance-headed (the plant FMU's kernels,
    included by its model C only, so it defines no symbol of its own)."""
    k = static_kernel(fn, real="double")
    guard = f"{k.name.upper()}_H"
    sizes = "".join(f"#define {k.name}_SZ_{s.upper()} {getattr(k, f'sz_{s}')}\n" for s in ("arg", "res", "iw", "w"))
    sizes += "".join(f"#define {k.name}_LEN_{fn.name_out(i)} {fn.nnz_out(i)}\n" for i in range(fn.n_out()))
    return (c_comment(provenance(f"CasADi CodeGenerator ({k.name}, static)", digest))
            + f"#ifndef {guard}\n#define {guard}\n\n#include <math.h>\n\n/* {k.signature} */\n{sizes}\n"
            + k.code + f"\n#endif /* {guard} */\n")


@dataclass(frozen=True)
class StaticKernel:
    """A CasADi function as C private to the file that includes it (see :func:`static_kernel`).

    ``code`` holds the evaluation function, named ``name``, and the static data and
    runtime helpers it uses, every other symbol renamed ``<name>_<id>`` and all of it
    ``static``. ``signature`` is CasADi's one-line description of the inputs and
    outputs; ``sz_arg`` .. ``sz_w`` size the work arrays of one call.
    """

    name: str
    signature: str
    code: str
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int


def _top_level_items(text: str) -> list[str]:
    """Split C source into its top-level items, in order: preprocessor lines, comments,
    declarations and function definitions, one string each."""
    items: list[str] = []
    i, n, start, depth = 0, len(text), 0, 0

    def flush(end: int) -> None:
        nonlocal start
        chunk = text[start:end].strip()
        if chunk:
            items.append(chunk)
        start = end

    while i < n:
        c = text[i]
        if depth == 0 and c == "#" and not text[start:i].strip():
            end = text.find("\n", i)
            while end != -1 and text[end - 1] == "\\":
                end = text.find("\n", end + 1)
            i = n if end == -1 else end
            flush(i)
        elif text.startswith("/*", i):
            end = text.index("*/", i) + 2
            if depth == 0 and not text[start:i].strip():
                flush(i)
                flush(end)
            i = end
        elif text.startswith("//", i):
            end = text.find("\n", i)
            i = n if end == -1 else end
        elif c in "\"'":
            j = i + 1
            while text[j] != c:
                j += 2 if text[j] == "\\" else 1
            i = j + 1
        elif c == "{":
            depth += 1
            i += 1
        elif c == "}":
            depth -= 1
            i += 1
            if depth == 0 and not text[i:].lstrip().startswith(";"):
                flush(i)
        elif c == ";" and depth == 0:
            i += 1
            flush(i)
        else:
            i += 1
    flush(n)
    return items


def _defined_name(item: str) -> str | None:
    """The identifier a top-level declaration or definition defines (None for
    preprocessor lines and comments)."""
    if item.startswith(("#", "/*")):
        return None
    names = re.findall(r"[A-Za-z_]\w*", re.split(r"[(\[=;{]", item, maxsplit=1)[0])
    return names[-1] if names else None


#: CasADi's macros for special constants, and their C99 <math.h> spelling (an
#: uncertified controller, built with --allow-uncertified, may hold an infinity).
C99_MACROS = {"casadi_inf": "INFINITY", "casadi_nan": "NAN"}


def static_kernel(fn: ca.Function, real: str = "omr_real", precision: str = "double") -> StaticKernel:
    """Generate ``fn`` with CasADi and keep only what evaluating it needs, as static C.

    Keeps CasADi's evaluation function (``casadi_f0``) and, transitively, the static
    data and runtime helpers it refers to; drops every function CasADi's file exports
    (``<name>``, ``_n_in``, ``_name_in``, ``_sparsity_in``, ``_work``, ``_checkout``,
    ``_incref``, ``_casadi_version`` ...) and its preprocessor scaffolding, so a file
    that includes ``code`` defines no symbol of its own. ``casadi_real`` becomes
    ``real`` and ``casadi_int`` ``int``. The work sizes are read from CasADi's
    ``<name>_work`` (those of the generated code, not of ``fn``'s virtual machine).
    Raises :class:`ConfigError` if the kept code refers to anything else of CasADi's.
    In single ``precision`` the code is made single throughout
    (:func:`omr_codegen.precision.single_precision_c`).
    """
    import casadi as ca

    name = fn.name()
    prec = precisions.get(precision)
    gen = ca.CodeGenerator(f"{name}.c", {"casadi_int": "int", "with_export": False, "verbose": False,
                                         "casadi_real": prec.c_type})
    gen.add(fn)
    text = gen.dump()
    internal = set(re.findall(r"^#define (casadi_\w+) CASADI_PREFIX\(\w+\)$", text, re.M))
    items = _top_level_items(text)
    defs: dict[str, tuple[int, str]] = {}
    for k, item in enumerate(items):
        defined = _defined_name(item)
        if defined in internal:
            defs[defined] = (k, item)
    if "casadi_f0" not in defs:
        raise BuildError("casadi", name, "CasADi's output defines no casadi_f0")
    keep: set[str] = set()
    todo = ["casadi_f0"]
    while todo:
        sym = todo.pop()
        if sym not in keep:
            keep.add(sym)
            todo += [ref for ref in re.findall(r"\bcasadi_\w+", defs[sym][1]) if ref in defs]
    kept = [defs[sym][1] for sym in sorted(keep, key=lambda s: defs[s][0])]
    kept = [item if item.startswith("static ") else "static " + item for item in kept]
    code = "\n\n".join(kept)
    if prec is precisions.SINGLE:
        code = precisions.single_precision_c(code, name)
    unknown = set(re.findall(r"\b(?:casadi|CASADI)_\w+", code)) - keep - {"casadi_real", "casadi_int", *C99_MACROS}
    if unknown:
        raise BuildError("casadi", name, f"CasADi's code refers to {', '.join(sorted(unknown))}, which the "
                         "generator cannot make self-contained")
    sizes = dict(re.findall(r"if \(sz_(arg|res|iw|w)\) \*sz_\1 = (\d+);", text))
    if sorted(sizes) != ["arg", "iw", "res", "w"]:
        raise BuildError("casadi", name, "CasADi's output has no work-size function")

    def rename(match: re.Match[str]) -> str:
        word = match.group(0)
        return {"casadi_f0": name, "casadi_real": real, "casadi_int": "int", **C99_MACROS}.get(word,
                                                                                          f"{name}_{word[7:]}")

    signature = re.search(rf"^/\* ({re.escape(name)}:\(.*\)->\(.*\)) \*/$", text, re.M)
    return StaticKernel(name=name, signature=signature.group(1) if signature else name,
                        code=re.sub(r"\bcasadi_\w+", rename, code) + "\n",
                        **{f"sz_{k}": int(v) for k, v in sizes.items()})


def _fmt(v: float) -> str:
    return repr(float(v))


def _vec(v) -> str:
    return "[" + ", ".join(_fmt(x) for x in v) + "]"


def _wheel_lines(robot: RobotSpec) -> list[str]:
    """One line per wheel, as the robot file gives it (exact numbers as written)."""
    lines = []
    for i, w in enumerate(robot.layout(), start=1):
        if w.x is not None:
            where = f"x = {float(w.x):g} m, y = {float(w.y):g} m"
        else:
            where = f"at {float(w.angle_deg):g} deg, {float(w.distance):g} m from the centre"
        lines.append(f"wheel {i} (u{i}): {where}, heading {float(w.heading_deg):g} deg, "
                     f"roller {float(w.roller_deg):g} deg")
    return lines


def controller_context(lowered: Lowered) -> dict[str, object]:
    """Plain data for the controller templates (all logic here, layout in templates)."""
    from omr_codegen.lower import pofc_state_layout, pofc_state_size

    robot, controller = lowered.robot, lowered.controller
    g = controller.pofc
    observers = lowered.observers
    gain_lines = [f"Lambda = {_vec(g.Lambda)} 1/s", f"K_d = {_vec(g.K_d)}", f"omega_o = {_vec(g.omega_o)} rad/s"]
    if g.input_gain != "paper":  # the paper's M = I adds no line: its C stays as it was
        gain_lines.insert(1, f"K_d in 1/s: tau = (-K_d s_hat - w1_hat) / b_hat")
        gain_lines.append(f"b_hat = {_vec(g.b_hat)} (input gain, {g.rule()}; m/(V s^2), rad/(V m s^2))")
    for i in range(g.order + 2):
        gain_lines.append(f"lambda_{i} = {_vec(o.gains[i] for o in observers)}")
    layout = pofc_state_layout(controller)
    state_lines = [f"xhat[{i}] = {name}" for i, name in enumerate(layout)]
    nu = lowered.wheel_count
    return {
        "order": g.order, "nx": pofc_state_size(controller), "T_s": _fmt(controller.T_s),
        "u_max": _fmt(controller.u_max), "nu": nu, "api_version": API_VERSION,
        "u_names": ", ".join(f"u{i}" for i in range(1, nu + 1)),
        "gain_lines": gain_lines, "state_lines": state_lines, "w_index": layout.index("w1_hat_x"),
        "wheel_lines": _wheel_lines(robot),
    }


def render_controller(lowered: Lowered, out: Path, digest: str, example_input: str) -> list[str]:
    """Write the controller C into ``out``: the public headers, one self-contained
    ``.c`` per controller (its CasADi kernel static inside, see :func:`static_kernel`),
    the example program, its input ``example_input`` (CSV text) and a Makefile. Every
    ``.c`` compiles on its own and all of them link together; the objects export only
    the functions the headers declare. Returns the names written."""
    robot, controller = lowered.robot, lowered.controller
    env = environment()
    written: list[str] = []
    prec = precisions.get(lowered.precision)
    real = {"real_type": prec.c_type, "precision": prec.name, "fabs": f"fabs{prec.suffix}",
            "input_limit": "OMR_INPUT_LIMIT" if prec is precisions.DOUBLE else "(omr_real)OMR_INPUT_LIMIT"}
    casadi_version = library_version("casadi")
    pofc = {"kernel": static_kernel(lowered.pofc, precision=prec.name), "casadi_version": casadi_version, **real}
    rac = {"kernel": static_kernel(lowered.rac, precision=prec.name), "casadi_version": casadi_version, **real}
    ctx = controller_context(lowered)
    model_lines = [f"{k} = {_fmt(v)}" for k, v in robot.parameters().items()]
    rac_gain_lines = [f"K_p = {_vec(controller.rac.K_p)} 1/s^2", f"K_d = {_vec(controller.rac.K_d)} 1/s"]
    rac_ctx = {key: ctx[key] for key in ("u_max", "nu", "u_names", "wheel_lines")}
    renders: list[tuple[str, str, dict[str, object]]] = [
        ("controller/omr_real.h.jinja", "omr_real.h", real),
        ("controller/omr_status.h.jinja", "omr_status.h", {"api_version": API_VERSION}),
        ("controller/omr_pofc.h.jinja", "omr_pofc.h", ctx),
        ("controller/omr_pofc.c.jinja", "omr_pofc.c", {**ctx, **pofc}),
        ("controller/omr_rac.h.jinja", "omr_rac.h", {**rac_ctx, "model_lines": model_lines,
                                                     "gain_lines": rac_gain_lines}),
        ("controller/omr_rac.c.jinja", "omr_rac.c", {**rac, **rac_ctx}),
        ("controller/example.c.jinja", "example.c", {"nu": ctx["nu"]}),
        ("controller/Makefile.jinja", "Makefile", {}),
    ]
    for template, target, context in renders:
        text = env.get_template(template).render(header=provenance(template, digest), **context)
        write_text(out / target, text)
        written.append(target)
    write_text(out / "example_input.csv", example_input)
    written.append("example_input.csv")
    for path in sorted((TEMPLATES / "controller" / "arm").iterdir()):  # the bare-metal example, as is
        comment = c_comment(provenance(f"controller/arm/{path.name} (copied unchanged)", digest))
        write_text(out / "arm" / path.name, comment + path.read_text())
        written.append(f"arm/{path.name}")
    return written


#: A subtree of the generated tree: writes into the directory it is given.
Stage = Callable[["Lowered", Path, "Stamp | str"], list[str]]


def require_certificate(certificate: Certificate, allow_uncertified: bool = False) -> None:
    """Raise :class:`CertificateError` naming the failing checks, unless it holds
    (or ``allow_uncertified`` is set, for experiments)."""
    if not certificate.holds and not allow_uncertified:
        raise CertificateError([c.name for c in certificate.failures])


def generate(lowered: Lowered, certificate: Certificate, out_dir: str | Path = DEFAULT_OUT, *,
             stages: dict[str, Stage], force: bool = False, allow_uncertified: bool = False) -> GeneratedPaths:
    """Render the generated tree of ``lowered`` (its robot and controller) into ``out_dir``.

    ``certificate`` is the full certificate of these inputs
    (:func:`omr_codegen.certificate.certify_pipeline`); unless it holds, nothing is
    written and :class:`CertificateError` is raised (``allow_uncertified`` overrides).
    ``stages`` maps a subdirectory to a function writing into it, run in order (the
    CLI passes the controller C, then the FMU sources). The files are rendered into a scratch
    directory, then published: only files the tool owns are replaced (``force``
    overwrites others), each atomically; the manifest lists every file with its
    SHA-256, the inputs and the certificate. Returns a :class:`GeneratedPaths` record.
    """

    require_certificate(certificate, allow_uncertified)
    robot, controller = lowered.robot, lowered.controller
    stamp = make_stamp(robot, controller, certificate, lowered.precision)
    with scratch_directory("generate") as scratch:
        tmp = Path(scratch)
        for sub, stage in stages.items():
            stage(lowered, tmp / sub, stamp)
        about = {
            "generator": f"omr_codegen {__version__}", "casadi": library_version("casadi"),
            "sympy": library_version("sympy"),
            "build_sha256": stamp.digest, "inputs_sha256": inputs_digest(robot, controller),
            "robot": robot.as_dict(), "controller": controller.as_dict(), "precision": stamp.precision,
            "certificate": {"sha256": stamp.certificate_sha256, "holds": certificate.holds,
                            "summary": stamp.certificate_summary},
        }
        published = publish(read_tree(tmp), out_dir, stage="generate", force=force, prune=True, about=about)
    return GeneratedPaths(root=published.root, files=published.files, inputs_sha256=stamp.digest)
