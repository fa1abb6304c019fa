"""The JSON Schemas of the four file kinds (:mod:`omr_codegen.schema`).

They are generated from the loaders' keys and ranges, shipped in the package and named
by a ``#:schema`` line in every shipped TOML file. Within the subset a schema states
(keys, types, enumerations, ranges), the schema and the loader must agree: every file
the loader accepts the schema accepts, and the sampled bad values both refuse.
"""

from __future__ import annotations

import copy
import json
import tomllib
from decimal import Decimal
from pathlib import Path
from typing import Any, Callable

import pytest

jsonschema = pytest.importorskip("jsonschema", reason="jsonschema is in the test extra (pip install -e '.[test]')")

from omr_codegen import schema as sch  # noqa: E402
from omr_codegen.errors import ConfigError  # noqa: E402
from omr_codegen.spec import ControllerSpec, RobotSpec, toml_key  # noqa: E402

DATA = Path(sch.__file__).parent / "data"
SHIPPED = {
    "robot": ["robot.toml", "examples/ssl.toml", "examples/mecanum.toml"],
    "controller": ["controller.toml"],
    "scenario": ["scenarios/circle.toml", "scenarios/lemniscate.toml"],
    "study": sorted(f"studies/{p.name}" for p in (DATA / "studies").glob("*.toml")),
}


def validator(kind: str) -> Any:
    return jsonschema.Draft202012Validator(json.loads(sch.shipped_schema_text(kind)))


def plain(value: Any) -> Any:
    """A parsed TOML table with decimals as floats (what a JSON document holds)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [plain(v) for v in value]
    return float(value) if isinstance(value, Decimal) else value


# --------------------------------------------------------------------------- #
# Shipped and up to date
# --------------------------------------------------------------------------- #


def test_the_shipped_schemas_are_what_the_code_generates():
    stale = sch.write_schemas(check=True)
    assert not stale, f"stale schemas {stale}: run `python -m omr_codegen.schema` (or `make reference`)"
    for kind in sch.KINDS:
        document = json.loads(sch.shipped_schema_text(kind))
        jsonschema.Draft202012Validator.check_schema(document)
        assert document["$schema"] == sch.DRAFT
        assert sch.SUBSET in document["description"], "the description states the subset it checks"


def test_every_shipped_file_names_its_schema_and_validates():
    listed = {f for files in SHIPPED.values() for f in files}
    on_disk = {p.relative_to(DATA).as_posix() for p in DATA.rglob("*.toml")}
    assert listed == on_disk, "every shipped TOML file is checked against a schema"
    for kind, files in SHIPPED.items():
        for name in files:
            path = DATA / name
            first = path.read_text("utf-8").splitlines()[0]
            assert first.startswith(sch.SCHEMA_LINE), f"{name}: first line is not a #:schema line"
            target = (path.parent / first.removeprefix(sch.SCHEMA_LINE)).resolve()
            assert target == sch.shipped_schema_path(kind).resolve(), f"{name}'s #:schema line resolves to {target}"
            errors = [e.message for e in validator(kind).iter_errors(tomllib.loads(path.read_text("utf-8")))]
            assert not errors, f"{name}: {errors}"


def test_the_schema_verb_prints_the_shipped_schema(capsys):
    from omr_codegen.cli import main

    for kind in sch.KINDS:
        assert main(["schema", kind]) == 0
        assert capsys.readouterr().out == sch.shipped_schema_text(kind)
    assert main(["schema", "robots"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "schema = 'robots'" in err and "robot, controller, scenario, study" in err


def test_a_printed_robot_file_names_the_installed_schema_by_absolute_uri(capsys, tmp_path):
    """``omr-codegen robot`` prints a built-in file for the user's own directory: its
    ``#:schema`` line is the file:// URI of the shipped schema, so it resolves anywhere,
    and the file still loads to the same robot."""
    from omr_codegen.cli import main
    from omr_codegen.spec import load_robot

    for argv, packaged in ((["robot"], "robot.toml"), (["robot", "--example", "ssl"], "examples/ssl.toml")):
        assert main(argv) == 0
        out = capsys.readouterr().out
        first, _, rest = out.partition("\n")
        assert first == sch.SCHEMA_LINE + sch.shipped_schema_path("robot").resolve().as_uri()
        assert rest == (DATA / packaged).read_text("utf-8").partition("\n")[2], "only the #:schema line changes"
        copy_ = tmp_path / "elsewhere" / "mine.toml"
        copy_.parent.mkdir(exist_ok=True)
        copy_.write_text(out)
        assert load_robot(copy_) == load_robot(DATA / packaged)


def test_the_schema_line_changes_no_digest():
    """Digests are over parsed values: the #:schema comment leaves every one as it was."""
    from omr_codegen.scenarios import load_scenario
    from omr_codegen.spec import load_controller, load_robot

    def without_line(name: str) -> str:
        return (DATA / name).read_text("utf-8").partition("\n")[2]

    for name in SHIPPED["robot"]:
        table = tomllib.loads(without_line(name), parse_float=Decimal)
        assert RobotSpec.from_table(table).digest() == load_robot(DATA / name).digest()
    table = tomllib.loads(without_line("controller.toml"))
    assert ControllerSpec.from_table(table).digest() == load_controller().digest()
    for name in SHIPPED["scenario"]:
        stem = Path(name).stem
        assert load_scenario(stem).digest() == load_scenario(DATA / name).digest()


# --------------------------------------------------------------------------- #
# The schema and the loader agree on sampled files
# --------------------------------------------------------------------------- #


def toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, Decimal)):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_key(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def dump(table: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer for the tables these tests mutate."""
    def is_tables(v: Any) -> bool:
        return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)

    lines = [f"{toml_key(k)} = {toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)
             and not is_tables(v)]
    out = "\n".join(lines) + "\n"
    for k, v in table.items():
        name = prefix + toml_key(k)
        if isinstance(v, dict):
            out += f"\n[{name}]\n" + dump(v, name + ".")
        elif is_tables(v):
            for item in v:
                out += f"\n[[{name}]]\n" + dump(item, name + ".")
    return out


def loads(kind: str, table: dict[str, Any], tmp: Path) -> bool:
    """Does the loader accept ``table`` as a ``kind`` file (written as TOML in ``tmp``)?"""
    from omr_codegen.scenarios import load_scenario
    from omr_codegen.spec import load_controller, load_robot
    from omr_codegen.study.spec import load_study

    path = tmp / f"sample_{kind}.toml"
    path.write_text(dump(table))
    load: Callable[[Path], Any] = {"robot": load_robot, "controller": load_controller, "scenario": load_scenario,
                                   "study": load_study}[kind]
    try:
        load(path)
    except ConfigError:
        return False
    return True


def leaves(value: Any, path: tuple = ()) -> list[tuple]:
    """Every path to a scalar or array in a parsed table (into arrays of tables)."""
    out: list[tuple] = []
    if isinstance(value, dict):
        for k, v in value.items():
            out += leaves(v, path + (k,))
    elif isinstance(value, list) and value and all(isinstance(x, dict) for x in value):
        for i, v in enumerate(value):
            out += leaves(v, path + (i,))
    else:
        out.append(path)
    return out


def tables(value: Any, path: tuple = ()) -> list[tuple]:
    out: list[tuple] = []
    if isinstance(value, dict):
        out.append(path)
        for k, v in value.items():
            out += tables(v, path + (k,))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            if isinstance(v, dict):
                out += tables(v, path + (i,))
    return out


def at(table: Any, path: tuple) -> Any:
    for p in path:
        table = table[p]
    return table


def changed(table: dict[str, Any], path: tuple, value: Any = None, delete: bool = False) -> dict[str, Any]:
    out = copy.deepcopy(table)
    parent = at(out, path[:-1])
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    return out


#: Numbers tried at every numeric key: both sides of every range's ends.
GRID = (-1e13, -1e6, -1.0, 0.0, 1e-13, 1e-12, 1e-6, 1e-3, 0.5, 1.0, 80.0, 81.0, 1e5, 1e6, 2e6, 1e12, 1e13)

#: Where a number's range is tied to another key's value (outside the subset a schema
#: checks, as its description says): a window inside the duration, a distribution's
#: support inside the plant FMU's range, a factor keeping its parameter in range, a
#: payload time before the end, reference times increasing.
TIED = ("duration", "windows", "parameters", "mismatch", "waypoints")

#: Names that must be one the file's other keys define (the scenario's windows).
TIED_NAMES = {("accuracy", "window")}


def sampled_files(kind: str, name: str) -> list[tuple[str, dict[str, Any]]]:
    """``(what, table)`` for the shipped file ``name`` and its mutations: each table with
    an unknown key, each key removed, each value of the wrong type, each numeric value
    across the grid (integers as integers), each enumeration with a value outside it."""
    base = plain(tomllib.loads((DATA / name).read_text("utf-8"), parse_float=Decimal))
    out = [("as shipped", base)]
    for path in tables(base):
        out.append((f"unknown key in {path}", changed(base, path + ("zz_typo",), 1)))
    for path in leaves(base):
        out.append((f"without {path}", changed(base, path, delete=True)))
        value = at(base, path)
        wrong = 12345 if isinstance(value, str) else "text"
        out.append((f"{path} = {wrong!r}", changed(base, path, wrong)))
        if isinstance(value, str) and path not in TIED_NAMES:
            out.append((f"{path} = 'bogus'", changed(base, path, "bogus")))
        if any(p in TIED for p in path if isinstance(p, str)):
            continue
        numbers = [(path, value)] if isinstance(value, (int, float)) and not isinstance(value, bool) else []
        if isinstance(value, list):
            numbers = [(path + (i,), v) for i, v in enumerate(value) if isinstance(v, (int, float))
                       and not isinstance(v, bool)]
        for where, v in numbers:
            for g in GRID:
                new = int(g) if isinstance(v, int) else g
                if isinstance(where[-1], int) and not isinstance(at(base, where[:-1]), list):
                    continue
                out.append((f"{where} = {new!r}", changed(base, where, new)))
    return out


#: The shipped files mutated (a study on the paper robot: no model is derived per sample).
MUTATED = [("robot", "robot.toml"), ("robot", "examples/ssl.toml"), ("controller", "controller.toml"),
           ("scenario", "scenarios/circle.toml"), ("scenario", "scenarios/lemniscate.toml"),
           ("study", "studies/quick.toml")]


@pytest.mark.parametrize("kind,name", MUTATED, ids=[n for _, n in MUTATED])
def test_the_schema_and_the_loader_agree_on_sampled_files(kind, name, tmp_path):
    """On each sampled file, the loader and the schema give the same verdict: a file
    the loader accepts is accepted by the schema (it is never stricter), and a value the
    loader refuses within the subset (an unknown or missing key, a wrong type, a number
    out of its range, a value outside an enumeration) is refused by the schema too."""
    check = validator(kind)
    disagree, refused = [], 0
    for what, table in sampled_files(kind, name):
        by_loader = loads(kind, table, tmp_path)
        by_schema = check.is_valid(table)
        refused += not by_loader
        if by_loader != by_schema:
            disagree.append(f"{what}: loader {'accepts' if by_loader else 'refuses'}, schema "
                            f"{'accepts' if by_schema else 'refuses'}")
    assert refused > 10, "the mutations reach the loader's checks"
    assert not disagree, "\n".join(disagree[:20]) + (f"\n... {len(disagree)} in all" if len(disagree) > 20 else "")


def test_a_schema_that_forgets_a_range_is_caught(tmp_path, monkeypatch):
    """The agreement test's own negative case: a robot schema without the upper end of
    the parameters' range accepts m = 1e13, which the loader refuses."""
    document = json.loads(sch.shipped_schema_text("robot"))
    del document["properties"]["m"]["maximum"]
    broken = jsonschema.Draft202012Validator(document)
    table = changed(plain(tomllib.loads((DATA / "robot.toml").read_text("utf-8"))), ("m",), 1e13)
    assert broken.is_valid(table) and not loads("robot", table, tmp_path)
    assert not validator("robot").is_valid(table)

