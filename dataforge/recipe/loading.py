"""Reading recipe files: YAML read as recipes are (duplicate keys refused, ``1e-3`` a number, nesting and
alias expansion bounded), then validated into a ``Recipe``. Other files are read the same way with
``read_yaml`` (ablation specs, ``ablate.AblationSpec``)."""
from __future__ import annotations

import os
import re
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import yaml

from .sections import Recipe, apply_overrides, recipe_from_dict
from .settings import RecipeError, top_mapping

def load_recipe(path: str | os.PathLike, overrides: Mapping[str, Any] | None = None) -> Recipe:
    """Read and validate a recipe YAML file, after applying dotted ``overrides`` (see ``apply_overrides``).
    Raises RecipeError listing every problem."""
    source = str(path)
    data = read_yaml(path)
    if overrides:
        data = apply_overrides(top_mapping(data, source), overrides, source=source)
    return recipe_from_dict(data, Path(path).expanduser().parent, source=source)


def set_options(options: Iterable[str], source: str) -> dict[str, Any]:
    """Command-line ``--set KEY=VALUE`` options as dotted overrides (for ``load_recipe``): each VALUE is read
    as YAML, as the recipe's own values are ("640" a number, "1e-3" a float, "[en-US, hi-IN]" a list, "null" or
    nothing the default); a KEY given twice keeps its last value. RecipeError naming ``source`` and each bad
    option (no "=", no key, a value that is not YAML); the keys and values are checked when the recipe loads."""
    overrides: dict[str, Any] = {}
    problems = []
    for option in options:
        key, equals, text = option.partition("=")
        key = key.strip()
        if not equals or not key:
            problems.append((f"--set {option}", "expected KEY=VALUE with a dotted recipe key, e.g. camera.width=640"))
            continue
        try:
            overrides[key] = _parse_yaml(text, source)
        except RecipeError as err:  # "*" (VLN-CE's wildcard) is a YAML alias unless quoted
            problems.append((f"--set {key}", f"{err.message.split(', but found')[0]}; quote a string that YAML "
                                             f"reads otherwise: {key}=\"'{text}'\""))
    if problems:
        raise RecipeError(source, problems)
    return overrides


def read_yaml(path: str | os.PathLike, what: str = "recipe") -> Any:
    """The YAML file at ``path`` as plain Python, read as recipes are (duplicate keys refused, 1e-3 a number);
    RecipeError naming ``path`` (and the line and column) when it cannot be read or parsed; ``what`` names the
    kind of file in the message."""
    try:
        text = Path(path).expanduser().read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise RecipeError(str(path), [("", f"cannot read the {what}: {getattr(err, 'strerror', None) or err}")])
    return _parse_yaml(text, str(path))


def _parse_yaml(text: str, source: str) -> Any:
    try:
        return yaml.load(text, Loader=_RecipeLoader)
    except _YamlTooLarge as err:
        mark = err.problem_mark
        raise RecipeError(source, [(f"line {mark.line + 1}, column {mark.column + 1}", err.problem)]) from None
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark or err.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise RecipeError(source, [(where, f"invalid YAML: {err.problem or err.context}")]) from None
    except yaml.YAMLError as err:
        raise RecipeError(source, [("", f"invalid YAML: {err}")]) from None


# A recipe is a few hundred values a few levels deep; these stop a small file from exhausting the machine
# (an alias bomb: 500 bytes of nested anchors expand to billions of values; a 100000-deep list: RecursionError).
MAX_YAML_DEPTH = 100  # nesting levels of mappings and lists
MAX_YAML_VALUES = 100_000  # values after expanding aliases, the way every reader of the data sees them


class _YamlTooLarge(yaml.MarkedYAMLError):
    """A YAML document over MAX_YAML_DEPTH or MAX_YAML_VALUES, refused before it is built."""


class _RecipeLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys, reads 1e-3 as a number (YAML 1.1 alone wants 1.0e-3), and refuses
    documents nested deeper than MAX_YAML_DEPTH or expanding (through aliases) to over MAX_YAML_VALUES values."""

    _depth = 0

    def fetch_flow_collection_start(self, token_class):
        # the scanner looks ahead through every open [ or { at a cost that grows with their number: stop it early
        if self.flow_level >= MAX_YAML_DEPTH:
            raise _too_deep(self.get_mark())
        super().fetch_flow_collection_start(token_class)

    def compose_node(self, parent, index):
        if self._depth >= MAX_YAML_DEPTH:
            raise _too_deep(self.peek_event().start_mark)
        self._depth += 1
        try:
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def construct_document(self, node):
        _check_expanded_size(node)
        return super().construct_document(node)

    def construct_mapping(self, node, deep=False):
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if isinstance(key, typing.Hashable) and key in seen:
                raise yaml.constructor.ConstructorError(None, None, f"duplicate key {key!r}", key_node.start_mark)
            if isinstance(key, typing.Hashable):
                seen.add(key)
        return super().construct_mapping(node, deep)


def _too_deep(mark: yaml.Mark) -> _YamlTooLarge:
    return _YamlTooLarge(problem=f"nested deeper than {MAX_YAML_DEPTH} levels (MAX_YAML_DEPTH)", problem_mark=mark)


def _check_expanded_size(root: yaml.Node) -> None:
    """Raise _YamlTooLarge, at the node that crosses the limit, when ``root`` expands to over MAX_YAML_VALUES
    values or an alias refers to a node that contains it. Each node is counted once (shared ones by their
    size), so this costs the size of the file, not of the expansion; the recursion is bounded by MAX_YAML_DEPTH."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            raise _YamlTooLarge(problem="an alias refers to a node that contains it", problem_mark=node.start_mark)
        open_nodes.add(id(node))
        children = ([n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode)
                    else node.value if isinstance(node, yaml.SequenceNode) else [])
        total = 1 + sum(size(child) for child in children)
        if total > MAX_YAML_VALUES:
            raise _YamlTooLarge(problem=f"holds more than {MAX_YAML_VALUES} values once its aliases are expanded "
                                        "(MAX_YAML_VALUES)", problem_mark=node.start_mark)
        open_nodes.discard(id(node))
        sizes[id(node)] = total
        return total

    size(root)


_RecipeLoader.add_implicit_resolver("tag:yaml.org,2002:float",
                                    re.compile(r"^[-+]?(?:\d+\.?\d*|\.\d+)[eE][-+]?\d+$"), list("-+0123456789."))
