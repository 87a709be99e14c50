"""The reference documentation agrees with the code: docs/json-format.md, docs/cli.md and
the reserved names of docs/model-format.md.

docs/json-format.md marks what these tests read with HTML comments:

- ``<!-- keys: PATH -->`` before a table whose first column is `` `key` ``: the keys found
  at PATH in the compiled documents (``.`` the document, ``a.b`` a key, ``[]`` every item of a
  list, ``[k]`` its item k, ``*`` every value of an object, ``timings`` the file
  timings.json);
- ``<!-- example: MODEL PATH -->`` before a JSON block: the value at PATH in the document of
  ``models/MODEL.yaml`` (``@NAME``: of the YAML block marked ``<!-- model: NAME -->``); an
  object block is an excerpt, each of its keys equal to the document's;
- ``<!-- model: NAME -->`` before a YAML block: a model compiled by these tests.

The documents are those ``bgc compile`` writes, with the fault-diagnosis sections (``arrs``
... ``fsm``, and the reason when that stage has no solution). Every sparse matrix
(``plant.A`` ..., ``residual_form.M[]`` ...) must have exactly the keys of the ``plant.A`` and
``plant.A.entries[]`` tables. The residual-form variables (``FORM_VARIABLES``) are the only
names besides ``symbols`` and ``functions`` in fault-diagnosis expressions, and every reserved
name is in the list of docs/model-format.md.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path
from typing import Any

import pytest
import sympy

from bgc.bondgraph.expr import FORM_VARIABLES, RESERVED_NAMES
from bgc.cli import EXIT_INVALID, EXIT_NO_SOLUTION, EXIT_OK, _parser, main
from bgc.codegen.diagnosis_report import parse_back_functions
from bgc.codegen.json_report import compiled_document, parse_back
from bgc.pipeline import Compiled, run

from .conftest import MODELS, ROOT, compile_cli

JSON_DOC = ROOT / "docs" / "json-format.md"
CLI_DOC = ROOT / "docs" / "cli.md"
MODEL_DOC = ROOT / "docs" / "model-format.md"


MARKER = re.compile(r"^<!--\s*(keys|example|model):\s*(.*?)\s*-->\s*$")
FENCE = re.compile(r"^```(\w*)\s*$")
CODE_SPAN = re.compile(r"`([^`\n]+)`")
PATH_TOKEN = re.compile(r"\.?(?:([A-Za-z_]\w*)|\[(\d*)\]|(\*))")


def _document(compiled: Compiled) -> dict[str, Any]:
    """The compiled document as a reader of the JSON file sees it (as ``bgc compile`` writes it)."""
    document = compiled_document(
        compiled.plant, compiled.diagnosis, compiled.diagnosis_error, compiled.observer
    )
    return json.loads(json.dumps(document))


def _after(lines: list[str], start: int) -> int:
    """Index of the first non-blank line at or after ``start``."""
    while start < len(lines) and not lines[start].strip():
        start += 1
    return start


def _fenced_block(lines: list[str], start: int, language: str) -> str:
    i = _after(lines, start)
    opening = FENCE.match(lines[i]) if i < len(lines) else None
    assert opening and opening.group(1) == language, (
        f"line {i + 1}: expected a ```{language} block after the marker"
    )
    end = next(j for j in range(i + 1, len(lines)) if lines[j].strip() == "```")
    return "\n".join(lines[i + 1 : end])


def _table_keys(lines: list[str], start: int) -> list[str]:
    i = _after(lines, start)
    rows = []
    while i < len(lines) and lines[i].startswith("|"):
        rows.append(lines[i])
        i += 1
    assert len(rows) >= 3, f"line {start + 1}: expected a table after the keys marker"
    keys = []
    for row in rows[2:]:
        first = row.strip("|").split("|")[0].strip()
        match = re.fullmatch(r"`([^`]+)`", first)
        assert match, f"first column of table row {row!r} is not a `key`"
        keys.append(match.group(1))
    return keys


def _markers(text: str) -> list[tuple[str, str, int]]:
    lines = text.splitlines()
    return [
        (m.group(1), m.group(2), i + 1) for i, line in enumerate(lines) if (m := MARKER.match(line))
    ]


def _values_at(value: Any, path: str) -> list[Any]:
    """Every value found at ``path``; a missing key or index gives nothing."""
    values = [value]
    if path == ".":
        return values
    position = 0
    while position < len(path):
        match = PATH_TOKEN.match(path, position)
        assert match and match.end() > position, f"bad path {path!r}"
        position = match.end()
        key, index, star = match.groups()
        found = []
        for v in values:
            if key is not None and isinstance(v, dict) and key in v:
                found.append(v[key])
            elif index is not None and isinstance(v, list):
                found += v if index == "" else v[int(index) : int(index) + 1]
            elif star is not None and isinstance(v, dict):
                found += list(v.values())
        values = found
    return values


@pytest.fixture(scope="module")
def json_doc() -> str:
    return JSON_DOC.read_text(encoding="utf-8")


@pytest.fixture(scope="module")
def manipulator(zoo) -> dict[str, Any]:
    return _document(zoo["single_link_manipulator"])


@pytest.fixture(scope="module")
def documents(zoo, json_doc: str, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The documents of every zoo model and of every model written in json-format.md."""
    folder = tmp_path_factory.mktemp("doc_models")
    lines = json_doc.splitlines()
    result = {name: _document(compiled) for name, compiled in zoo.items()}
    for kind, name, line in _markers(json_doc):
        if kind == "model":
            model = folder / f"{name}.yaml"
            model.write_text(_fenced_block(lines, line, "yaml") + "\n", encoding="utf-8")
            result[f"@{name}"] = _document(run(model))
    return result


@pytest.fixture(scope="module")
def timings(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = compile_cli(tmp_path_factory.mktemp("timings"), MODELS / "single_link_manipulator.yaml")
    return json.loads((out / "timings.json").read_text(encoding="utf-8"))


# --- docs/json-format.md ----------------------------------------------------------------


def test_every_top_level_and_plant_key_is_documented(json_doc: str, manipulator):
    mentioned = set(CODE_SPAN.findall(json_doc))
    assert set(manipulator) - mentioned == set()
    assert set(manipulator["plant"]) - mentioned == set()


def test_key_tables_list_exactly_the_keys_in_the_output(json_doc: str, documents, timings):
    lines = json_doc.splitlines()
    tables = {
        path: _table_keys(lines, line) for kind, path, line in _markers(json_doc) if kind == "keys"
    }
    assert {".", "plant"} <= set(tables), "the top-level and plant key tables are marked"
    assert set(DIAGNOSIS_TABLES) <= set(tables), (
        f"the fault-diagnosis key tables are marked: {sorted(set(DIAGNOSIS_TABLES) - set(tables))}"
    )
    for path, keys in tables.items():
        assert len(keys) == len(set(keys)), f"{path}: a key is listed twice"
        if path == "timings":
            found = [timings]
        else:
            found = [v for document in documents.values() for v in _values_at(document, path)]
        objects = [v for v in found if isinstance(v, dict)]
        assert objects, f"{path}: no model on the page or in models/ has such an object"
        actual = set().union(*(set(o) for o in objects))
        assert set(keys) - actual == set(), f"{path}: documented keys bgc does not write"
        assert actual - set(keys) == set(), f"{path}: keys bgc writes that the table lacks"


def _check_sparse(matrix: dict[str, Any], keys: set[str], entry_keys: set[str], where: str):
    assert set(matrix) == keys, where
    rows, columns = matrix["shape"]
    assert all(set(entry) == entry_keys for entry in matrix["entries"]), where
    positions = [(entry["row"], entry["col"]) for entry in matrix["entries"]]
    assert positions == sorted(set(positions)), f"{where}: entries not sorted or repeated"
    assert all(0 <= i < rows and 0 <= j < columns for i, j in positions), where


def test_every_sparse_matrix_has_the_documented_keys(json_doc: str, documents):
    lines = json_doc.splitlines()
    (line,) = [n for kind, path, n in _markers(json_doc) if kind == "keys" and path == "plant.A"]
    (entry_line,) = [
        n for kind, path, n in _markers(json_doc) if kind == "keys" and path == "plant.A.entries[]"
    ]
    matrix_keys, entry_keys = set(_table_keys(lines, line)), set(_table_keys(lines, entry_line))
    diagnosis = 0
    for source, document in documents.items():
        for name in ("A", "B", "C", "D", "G", "H"):
            _check_sparse(document["plant"][name], matrix_keys, entry_keys, f"{source} {name}")
        for path in ("residual_form.M[]", "residual_form.N[]", "residual_form.M3n"):
            for matrix in _values_at(document, path):
                _check_sparse(matrix, matrix_keys, entry_keys, f"{source} {path}")
                diagnosis += 1
    assert diagnosis, "no model has residual-form matrices"


def test_fsm_ones_index_the_columns(documents):
    for source, document in documents.items():
        fsm = document["fsm"]
        if fsm is None:
            continue
        assert len(fsm["ones"]) == len(fsm["rows"]), source
        for ones in fsm["ones"]:
            assert ones == sorted(set(ones)), source
            assert all(0 <= j < len(fsm["columns"]) for j in ones), source
        assert list(fsm["Db"]) == list(fsm["Ib"]) == fsm["columns"], source


def test_examples_are_real_output(json_doc: str, documents):
    lines = json_doc.splitlines()
    examples = [(spec, line) for kind, spec, line in _markers(json_doc) if kind == "example"]
    assert examples
    for spec, line in examples:
        source, _, path = spec.partition(" ")
        assert source in documents, f"line {line}: unknown model {source!r}"
        shown = json.loads(_fenced_block(lines, line, "json"))
        (actual,) = _values_at(documents[source], path or ".")
        if isinstance(shown, dict) and isinstance(actual, dict):
            assert shown, f"line {line}: empty excerpt"
            for key, value in shown.items():
                assert key in actual, f"line {line}: {source} {path}: no key {key!r}"
                assert actual[key] == value, f"line {line}: {source} {path}: {key!r} differs"
        else:
            assert shown == actual, f"line {line}: {source} {path} differs"


def test_timings_keys_are_documented(json_doc: str, timings):
    mentioned = set(CODE_SPAN.findall(json_doc))
    assert set(timings) | set(timings["stages_s"]) <= mentioned


def _expressions(document: dict[str, Any]) -> list[str]:
    """The expression strings that must parse back with the document's symbols alone."""
    plant = document["plant"]
    texts = [
        *document["signals"].values(),
        *document["state_equations"].values(),
        *document["output_equations"].values(),
        *document["dependent_storage"].values(),
        *(o["combination"] for o in document["offsets"] if o["kind"] == "signal"),
        *plant["phi"].values(),
        *plant["phi_y"].values(),
        *plant["psi"],
    ]
    for name in ("A", "B", "C", "D", "G", "H"):
        texts += [entry["expr"] for entry in plant[name]["entries"]]
    return texts


#: The key tables of the fault-diagnosis sections that json-format.md must have.
DIAGNOSIS_TABLES = (
    "arrs[]",
    "residual_form",
    "residual_form.Upsilon",
    "earr",
    "iearr",
    "iearr.absolute[]",
    "iearr.absolute[].terms[]",
    "iearr.window[]",
    "iearr.exact[]",
    "fsm",
    "offsets[]",
)
#: Names that ARR-section expressions may use besides the symbol table and the functions:
#: the window's local time and length, and the integration variable (reserved in models).
WINDOW_NAMES = ("sigma_window", "T_window", "tau_integration")


def _arr_expressions(document: dict[str, Any]) -> list[str]:
    """The expression strings of the fault-diagnosis sections (signals as functions of t)."""
    texts = [
        *(a["expression"] for a in document["arrs"]),
        *(o["combination"] for o in document["offsets"] if o["kind"] == "storage"),
    ]
    form = document["residual_form"]
    if form is not None:
        matrices = [
            *form["M"],
            *form["N"],
            *([form["M3n"], form["Upsilon"]] if "M3n" in form else []),
        ]
        texts += [entry["expr"] for m in matrices for entry in m["entries"]]
        texts += form["Psi"]
    if document["earr"] is not None:
        texts += document["earr"]["exact"] + document["earr"]["linear"]
    if document["iearr"] is not None:
        for absolute in document["iearr"]["absolute"]:
            texts += [absolute["expression"], *(t["coefficient"] for t in absolute["terms"])]
        for window in [*document["iearr"]["window"], *document["iearr"]["exact"]]:
            texts += [window["kernel"], *window["boundary"], *window["weights"]]
            texts += [window["nonlinear_integrand"]] if "nonlinear_integrand" in window else []
    return texts


def test_expressions_parse_back_with_the_symbol_table(documents):
    for source, document in documents.items():
        symbols = document["symbols"]
        names = {sympy.Symbol(name, real=True) for name in symbols}
        for text in _expressions(document):
            expression = parse_back(text, symbols)
            assert expression.free_symbols <= names, f"{source}: {text}"
            assert expression == sympy.sympify(
                text, locals={n: sympy.Symbol(n, real=True) for n in symbols}
            )


def test_arr_expressions_parse_back_with_symbols_and_functions(documents):
    assert set(WINDOW_NAMES) == FORM_VARIABLES
    checked = 0
    for source, document in documents.items():
        symbols, functions = document["symbols"], document["functions"]
        assert len(functions) == len(set(functions)), source
        assert not (set(symbols) | set(functions)) & set(WINDOW_NAMES), source
        names = set(symbols) | set(WINDOW_NAMES)
        time = {sympy.Symbol("t"), sympy.Symbol("tau_integration", real=True)}
        # The recipe of json-format.md, without bgc.
        plain: dict[str, Any] = {n: sympy.Symbol(n, real=True) for n in symbols}
        plain.update({n: sympy.Function(n, real=True) for n in functions})
        plain.update(
            t=sympy.Symbol("t"),
            sigma_window=sympy.Symbol("sigma_window", real=True),
            T_window=sympy.Symbol("T_window", positive=True),
            tau_integration=sympy.Symbol("tau_integration", real=True),
        )
        for text in _arr_expressions(document):
            expression = parse_back_functions(text, symbols, functions)
            assert {s.name for s in expression.free_symbols} <= names, f"{source}: {text}"
            for call in expression.atoms(sympy.core.function.AppliedUndef):
                assert call.func.__name__ in functions, f"{source}: {text}"
                assert len(call.args) == 1 and call.args[0] in time, f"{source}: {text}"
            assert expression == sympy.sympify(text, locals=plain), f"{source}: {text}"
            checked += 1
    assert checked


def test_internal_variables_never_appear_in_expressions(documents):
    internal = re.compile(r"\b[ef]\[\d+\]|der\(|__law")
    for source, document in documents.items():
        bonds = [b[k] for b in document["causality"] for k in ("effort", "flow") if k in b]
        for text in [*_expressions(document), *_arr_expressions(document), *bonds]:
            assert not internal.search(text), f"{source}: {text}"


# --- docs/cli.md --------------------------------------------------------------------------


def _code_text(markdown: str) -> str:
    """Everything inside code spans and fenced code blocks."""
    blocks = re.findall(r"^```[^\n]*\n(.*?)^```", markdown, flags=re.S | re.M)
    outside = re.sub(r"^```[^\n]*\n.*?^```", "", markdown, flags=re.S | re.M)
    return "\n".join([*blocks, *CODE_SPAN.findall(outside)])


def _in_code(token: str, code: str) -> bool:
    return re.search(rf"(?<![\w-]){re.escape(token)}(?![\w-])", code) is not None


def _commands(parser: argparse.ArgumentParser):
    """(subcommand name, its parser) for every subcommand."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


def _arguments(parser: argparse.ArgumentParser) -> list[str]:
    """Every option string, positional argument and positional choice of a parser."""
    tokens: list[str] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            continue
        if action.option_strings:
            tokens += action.option_strings
        else:
            tokens.append(action.dest)
            tokens += [str(c) for c in action.choices or ()]
    return tokens


def test_every_command_and_option_is_documented():
    markdown = CLI_DOC.read_text(encoding="utf-8")
    code = _code_text(markdown)
    parser = _parser()
    commands = dict(_commands(parser))
    assert set(commands) == {
        "compile",
        "check",
        "observer",
        "calibrate",
        "evaluate",
        "simulate",
        "generate",
    }
    missing = [t for t in _arguments(parser) if not _in_code(t, code)]
    for name, subparser in commands.items():
        if not re.search(rf"^#+ `bgc {name}`", markdown, flags=re.M):
            missing.append(f"section `bgc {name}`")
        missing += [f"{name} {t}" for t in _arguments(subparser) if not _in_code(t, code)]
    assert missing == []


def test_exit_statuses_are_documented():
    markdown = CLI_DOC.read_text(encoding="utf-8")
    rows = {int(m) for m in re.findall(r"^\| (\d+) \|", markdown, flags=re.M)}
    assert {EXIT_OK, EXIT_INVALID, EXIT_NO_SOLUTION} <= rows


# --- docs/model-format.md -----------------------------------------------------------------


def test_every_reserved_name_is_listed():
    markdown = MODEL_DOC.read_text(encoding="utf-8")
    (item,) = re.findall(r"^- \*\*Reserved names\*\*.*?(?=^- |^#|\Z)", markdown, flags=re.S | re.M)
    listed = set(CODE_SPAN.findall(item))
    assert RESERVED_NAMES - listed == set(), "reserved names the list lacks"
    assert listed - RESERVED_NAMES == set(), "names listed as reserved that bgc accepts"


def test_the_error_example_is_real_output(tmp_path: Path, capsys):
    """The example of 'Errors and warnings' prints what the page says, bond numbers included
    (from 1, as bgc numbers bonds everywhere), and no page locates a bond as ``bonds[k]``."""
    markdown = MODEL_DOC.read_text(encoding="utf-8")
    lines = markdown.splitlines()
    (start,) = [i for i, line in enumerate(lines) if "this `bad.yaml`" in line]
    model = tmp_path / "bad.yaml"
    model.write_text(_fenced_block(lines, start + 1, "yaml") + "\n", encoding="utf-8")
    shown = markdown.split("this `bad.yaml`", 1)[1].split("\n    bgc: ", 1)[1]
    block = shown.splitlines()[1:]
    block = block[: next((i for i, line in enumerate(block) if not line.strip()), len(block))]
    shown_lines = ["bgc: " + shown.splitlines()[0]] + [line[4:] for line in block]
    assert main(["check", str(model)]) == EXIT_INVALID
    printed = capsys.readouterr().err.replace(str(model), "bad.yaml").splitlines()
    assert printed == shown_lines
    for page in sorted((ROOT / "docs").glob("*.md")):
        assert not re.search(r"bonds\[\d*\]", page.read_text(encoding="utf-8")), page.name


def test_the_docs_speak_of_the_project_not_of_issues():
    for page in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        found = re.findall(
            r"\bissues? \d+|\bissue's\b", page.read_text(encoding="utf-8"), flags=re.I
        )
        assert not found, (page.name, found)


def test_bond_expressions_parse_back_and_input_derivatives_are_listed(documents):
    """Every name in a bond's effort or flow is in ``symbols``; the input derivatives are the
    plant inputs after the model's when the equations use them, and listed either way."""
    checked = 0
    for source, document in documents.items():
        symbols = document["symbols"]
        names = {sympy.Symbol(n, real=True) for n in symbols}
        for bond in document["causality"]:
            for key in ("effort", "flow"):
                if key in bond:
                    assert parse_back(bond[key], symbols).free_symbols <= names, (source, bond)
                    checked += 1
        derivatives = [d["name"] for d in document["input_derivatives"]]
        assert all(symbols[d] == "input_derivative" for d in derivatives), source
        assert document["plant"]["inputs"][: len(document["inputs"])] == document["inputs"]
        assert set(document["plant"]["inputs"][len(document["inputs"]) :]) <= set(derivatives)
    voltage = documents["single_link_manipulator_voltage"]
    assert [d["name"] for d in voltage["input_derivatives"]] == ["dV_dt"]
    assert voltage["plant"]["inputs"] == ["V"] and "dV_dt" in voltage["causality"][0]["flow"]
    assert checked
