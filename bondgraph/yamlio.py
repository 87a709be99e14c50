"""YAML 1.2 reading with line numbers, duplicate-key checks and no object construction.

The document is composed into nodes (with libyaml through ruamel.yaml.clib when
it is installed) and turned into :class:`LocatedMap` / :class:`LocatedList`
containers that remember the line of every key and item. Only the YAML 1.2 core
schema's scalars are built (null, bool, int, float, str): any other tag, such as
``!!python/object``, is an error, so a model file cannot run code.
"""

from __future__ import annotations

import math
from typing import Any

from ruamel.yaml import YAML
from ruamel.yaml.error import MarkedYAMLError, YAMLError
from ruamel.yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from .errors import ModelError, Problem

#: Upper bound on the number of nodes built (aliases can multiply a small file).
MAX_NODES = 2_000_000

_ALLOWED_TAGS = {
    f"tag:yaml.org,2002:{t}" for t in ("null", "bool", "int", "float", "str", "map", "seq")
}


class LocatedMap(dict):
    """A mapping that knows its own line and the line of each key (1-based)."""

    line: int | None = None
    key_lines: dict[str, int]


class LocatedList(list):
    """A list that knows its own line and the line of each item (1-based)."""

    line: int | None = None
    item_lines: list[int]


def line_of(container: Any, key: Any = None) -> int | None:
    """The line of ``container[key]`` (or of the container itself), if known."""
    if key is None:
        return getattr(container, "line", None)
    if isinstance(container, LocatedMap):
        return container.key_lines.get(key)
    if (
        isinstance(container, LocatedList)
        and isinstance(key, int)
        and 0 <= key < len(container.item_lines)
    ):
        return container.item_lines[key]
    return None


class _Builder:
    def __init__(self, yaml: YAML, file: str):
        self.yaml = yaml
        self.file = file
        self.count = 0
        self.problems: list[Problem] = []

    def build(self, node: Node, path: str = "") -> Any:
        self.count += 1
        if self.count > MAX_NODES:
            raise ModelError(
                [
                    Problem(
                        self.file,
                        None,
                        "yaml",
                        f"more than {MAX_NODES} YAML nodes (alias expansion?)",
                    )
                ]
            )
        line = node.start_mark.line + 1
        if node.tag not in _ALLOWED_TAGS:
            self.problems.append(
                Problem(
                    self.file,
                    line,
                    path or "yaml",
                    f"tag '{node.tag}' is not allowed in a model file",
                )
            )
            return None
        if isinstance(node, MappingNode):
            result = LocatedMap()
            result.line, result.key_lines = line, {}
            for key_node, value_node in node.value:
                key = self.build(key_node, path)
                key_line = key_node.start_mark.line + 1
                if not isinstance(key, str | int | float | bool):
                    self.problems.append(
                        Problem(
                            self.file, key_line, "yaml", "expected a plain key, found a complex key"
                        )
                    )
                    continue
                key = str(key)
                where = f"{path}.{key}" if path else key
                if key in result:
                    self.problems.append(
                        Problem(
                            self.file,
                            key_line,
                            where,
                            f"duplicate key '{key}' (first on line {result.key_lines[key]})",
                        )
                    )
                    continue
                result[key] = self.build(value_node, where)
                result.key_lines[key] = key_line
            return result
        if isinstance(node, SequenceNode):
            items = LocatedList()
            items.line, items.item_lines = line, []
            for i, item in enumerate(node.value):
                items.append(self.build(item, f"{path}[{i}]"))
                items.item_lines.append(item.start_mark.line + 1)
            return items
        assert isinstance(node, ScalarNode)
        return self.yaml.constructor.construct_object(node, deep=True)


def describe(value: Any) -> str:
    """What a YAML value is, for messages: ``a mapping``, ``a list``, ``nothing``, ``'text'``,
    ``int 3``."""
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "nothing"
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) >= 10**60:
        return f"an int of {len(str(abs(value)))} digits"
    text = repr(value) if isinstance(value, str) else f"{type(value).__name__} {value!r}"
    return text if len(text) <= 200 else f"{text[:120]}... ({len(text)} characters)"


def finite_number(value: Any) -> float | None:
    """A YAML int or float as a finite float, else None (bools are not numbers)."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    try:
        number = float(value)
    except OverflowError:  # an integer past the largest double
        return None
    return number if math.isfinite(number) else None


def percentage(value: Any) -> float | None:
    """A percentage written as text (``'5%'``) as a fraction (0.05), else None."""
    if not isinstance(value, str) or not value.strip().endswith("%"):
        return None
    try:
        number = float(value.strip()[:-1])
    except ValueError:
        return None
    return number / 100 if math.isfinite(number) else None


def read_yaml(text: str, file: str) -> Any:
    """Parse YAML 1.2 text into located plain data.

    Raises
    ------
    ModelError
        For a syntax error, a duplicate key, a disallowed tag, or too many nodes.
    """
    yaml = YAML(typ="safe", pure=False)
    try:
        node = yaml.compose(text)
    except MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        what = " ".join(str(x) for x in (exc.context, exc.problem) if x)
        raise ModelError([Problem(file, line, "yaml", f"invalid YAML: {what}")]) from None
    except YAMLError as exc:
        raise ModelError([Problem(file, None, "yaml", f"invalid YAML: {exc}")]) from None
    if node is None:
        return None
    builder = _Builder(yaml, file)
    try:
        document = builder.build(node)
    except (MarkedYAMLError, ValueError, RecursionError) as exc:
        if isinstance(exc, ModelError):
            raise
        raise ModelError([Problem(file, None, "yaml", f"invalid YAML value: {exc}")]) from None
    if builder.problems:
        raise ModelError(builder.problems)
    return document
