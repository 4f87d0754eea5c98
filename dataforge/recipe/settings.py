"""The setting machinery of the recipe: ``setting`` (a dataclass field and the rules the loader applies to it),
``Section`` (the base of the frozen sections), and the generic validator, which walks the field types (bool,
int, float, str, Literal, ``tuple[X, ...]``, ``X | Y``, nested sections) and reports every problem at once in
a ``RecipeError``, one ``<file>: <dotted.path>: <message>`` line each. Nothing here knows the recipe's own
sections (``dataforge.recipe.sections``): ``section_from_dict`` and ``apply_overrides`` take the section type
at the top of the file (a Recipe, or another kind of file, such as an ablation spec)."""
from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import operator
import os
import re
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, NamedTuple, NewType, Union

from ..errors import InputError

# ---------------------------------------------------------------- value types beyond the builtins

PathValue = NewType("PathValue", Path)  # a string in YAML, resolved against the recipe's folder
Location = NewType("Location", str)  # a PathValue, or a URI such as s3://bucket/prefix kept as it is
ByteSize = NewType("ByteSize", int)  # bytes: an integer or a string such as "256MB" or "1GiB"
CustomReader = NewType("CustomReader", str)  # "package.module:function" returning episodes
JSONMapping = NewType("JSONMapping", dict)  # free-form mapping of JSON values (str keys)

_CUSTOM_READER = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*:[A-Za-z_]\w*$")
PLAIN_NAME = (re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$"), "a plain name (letters, digits, '.', '_', '-')")
_SIZE = re.compile(r"^\s*(\d+(?:\.\d*)?|\.\d+)\s*([A-Za-z]*)\s*$")
_SIZE_UNITS = {"": 1, "b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "tb": 10**12,
               "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}


def parse_size(value: int | str) -> int:
    """Bytes in ``value``: an int, or a number with a unit B, kB, MB, GB, TB (powers of 1000) or KiB, MiB, GiB,
    TiB (powers of 1024), case-insensitive: ``parse_size("256MB") == 256_000_000``. Raises ValueError."""
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    match = _SIZE.match(value) if isinstance(value, str) else None
    if not match or match.group(2).lower() not in _SIZE_UNITS:
        raise ValueError(f"cannot read {value!r} as a size; use a whole number of bytes or a number with a unit "
                         "(B, kB, MB, GB, TB, KiB, MiB, GiB, TiB), e.g. '256MB'")
    return round(float(match.group(1)) * _SIZE_UNITS[match.group(2).lower()])


# ---------------------------------------------------------------- problems

class Problem(NamedTuple):
    path: str  # dotted path into the recipe, e.g. "inputs.languages[2]"; "" for the whole file
    message: str


class RecipeError(InputError):
    """Every problem found in one recipe. ``str(err)`` has one ``<file>: <path>: <message>`` line per problem;
    ``err.problems`` lists them; ``err.field`` / ``err.message`` are the first one's."""

    def __init__(self, file: object, problems: Iterable[tuple[str, str]]):
        self.problems = tuple(Problem(*p) for p in problems)
        super().__init__(file, self.problems[0].path, self.problems[0].message)

    def lines(self) -> list[str]:
        """One line per problem (a key or value with a line break in it is shown escaped)."""
        return ["\\n".join(": ".join(part for part in (self.file, p.path, p.message) if part).splitlines())
                for p in self.problems]

    def __str__(self) -> str:
        return "\n".join(self.lines())

    def __reduce__(self):
        return RecipeError, (self.file, self.problems)


# ---------------------------------------------------------------- field rules

def setting(default: Any = dataclasses.MISSING, *, factory: Callable[[], Any] | None = None, ge=None, gt=None,
            le=None, lt=None, pattern: tuple[re.Pattern, str] | None = None, min_items: int | None = None,
            unique: bool = False, canonical: bool = False, required: bool = False,
            required_unless: tuple[str, tuple] | None = None, only: tuple[str, tuple] | None = None,
            auto: Callable[[dict, "Context"], Any] | None = None,
            check: Callable[[Any, dict, "Context"], Iterable] | None = None, content: bool = True,
            wildcard: tuple[str, Any] | None = None):
    """A dataclass field plus the rules the loader applies to it.

    ge/gt/le/lt: number bounds. pattern: (regex, what it means) for strings. min_items / unique: for lists;
    canonical: sort a list of Literal values into the Literal's order. required: must be given.
    required_unless=(sibling, values): must be given unless the sibling field has one of ``values``.
    only=(sibling, values): may be given only when the sibling has one of ``values``; None otherwise.
    auto(siblings, ctx): the default when absent or null, computed once explicit values are known; an auto that
    returns None keeps the declared default (which is also what a section built directly in Python holds); one
    made by ``following`` records what it fills in (``section_from_dict``'s ``filled``).
    check(value, siblings, ctx): yields messages, or (path suffix, message) pairs, for cross-field rules.
    content=False: the field does not change the built data, so ``recipe_hash`` ignores it.
    wildcard=(mask, meaning): the mask alone, or anywhere in a list, stands for ``meaning`` (VLN-CE's "*" for
    every role or language), which is what the recipe then holds.
    """
    rules = {k: v for k, v in dict(ge=ge, gt=gt, le=le, lt=lt, pattern=pattern, min_items=min_items,
                                    unique=unique, canonical=canonical, required=required,
                                    required_unless=required_unless, only=only, auto=auto, check=check,
                                    wildcard=wildcard).items()
             if v is not None and v is not False}
    rules["content"] = content
    if factory is not None:
        return dataclasses.field(default_factory=factory, metadata=rules)
    return dataclasses.field(default=default, metadata=rules)


class Section:
    """Base of the recipe's frozen dataclasses."""

    def to_dict(self) -> dict:
        """Plain JSON-able dict of every field (paths as strings, tuples as lists)."""
        return plain(self)


# ---------------------------------------------------------------- validating a file

class Draft(NamedTuple):
    """A section being validated: its class and the values found so far."""
    cls: type
    values: dict


INVALID = object()  # marks a value that already produced a problem


def following(key: str, auto: Callable[[dict, "Context"], Any]) -> Callable[[dict, "Context"], Any]:
    """``auto`` as a default that follows the setting at dotted ``key`` (inputs.format, say): the values it
    fills in are recorded, so a build can say which settings took the default of that key's value."""
    def follow(siblings, ctx):
        return auto(siblings, ctx)
    follow.follows = key
    return follow


def overlap(key: str, other: str) -> bool:
    """Whether dotted keys ``key`` and ``other`` name the same setting or one lies inside the other."""
    return key == other or other.startswith(key + ".") or key.startswith(other + ".")


class Context:
    def __init__(self, root: type, base_dir: Path, default_name: str):
        self.root_cls = root  # the section type at the top of the file: Recipe, or another (an ablation spec)
        self.base_dir = base_dir
        self.default_name = default_name
        self.problems: list[Problem] = []
        self.root: dict = {}
        self.deferred: list[Callable[[], None]] = []  # auto defaults, run once explicit values are in
        self.checks: list[Callable[[], None]] = []  # cross-field rules, run last
        self.filled: dict[str, str] = {}  # dotted path -> the key whose default it took (``following``)

    def report(self, path: str, message: str) -> None:
        self.problems.append(Problem(path, message))

    def lookup(self, dotted: str) -> Any:
        """A value anywhere in the file being validated, or None when absent or invalid."""
        node: Any = Draft(self.root_cls, self.root)
        for part in dotted.split("."):
            node = node.values.get(part) if isinstance(node, Draft) else None
        return None if node is INVALID or isinstance(node, Draft) else node


def section_from_dict(cls: type, data: Mapping[str, Any], base_dir: str | os.PathLike, source: str,
                      filled: dict[str, str] | None = None):
    """Validate ``data`` into the section type ``cls`` (a Recipe, or a file of another kind declared with
    Section and ``setting``) by the rules above; relative paths resolve against ``base_dir``; ``source`` names
    the file in messages and gives the default name (its stem). Raises RecipeError listing every problem.
    ``filled``, when given, receives {dotted path: key followed} of each value a ``following`` default filled in."""
    default_name = Path(source).stem if not source.startswith("<") else "recipe"
    ctx = Context(cls, Path(os.path.abspath(Path(base_dir).expanduser())), default_name)
    draft = _section(cls, data, "", ctx, values=ctx.root)
    for resolve in ctx.deferred:  # resolving a section may queue more; the loop picks them up
        resolve()
    for check in ctx.checks:
        check()
    if ctx.problems:
        raise RecipeError(source, ctx.problems)
    if filled is not None:
        filled.update(ctx.filled)
    return _build(draft)


def with_dotted(data: Mapping[str, Any], overrides: Mapping[str, Any], root: type,
                source: str = "<overrides>") -> dict:
    """A deep copy of ``data`` (a file of the section type ``root``, e.g. a Recipe) with
    ``{"panorama.format": "equirect", ...}`` set; missing sections are created. Each dotted path must name a
    field of ``root`` (anything below a free-form mapping such as renderer.settings is allowed); otherwise
    RecipeError. Values are validated later (``section_from_dict``)."""
    result = copy.deepcopy(dict(data))
    problems = []
    for key, value in overrides.items():
        problem = _set_dotted(result, str(key), copy.deepcopy(value), root)
        if problem:
            problems.append(problem)
    if problems:
        raise RecipeError(source, problems)
    return result


def _set_dotted(data: dict, key: str, value: Any, root: type) -> Problem | None:
    parts = key.split(".")
    problem = _schema_problem(parts, root)
    if problem:
        return problem
    node = data
    for i, part in enumerate(parts[:-1]):
        child = node.get(part)
        if child is None:
            child = node[part] = {}
        elif not isinstance(child, dict):
            return Problem(".".join(parts[:i + 1]), f"expected a mapping in the recipe, got {_got(child)}")
        node = child
    node[parts[-1]] = value
    return None


def _schema_problem(parts: list[str], root: type) -> Problem | None:
    """Why dotted ``parts`` name no field of ``root``, or None when they do."""
    if not all(parts):
        return Problem(".".join(parts), "empty part in a dotted path")
    hint: Any = root
    for i, part in enumerate(parts):
        cls = _section_class(hint)
        if cls is None:
            if _strip_none(hint) is JSONMapping:
                return None  # free-form below this point
            return Problem(".".join(parts), f"{'.'.join(parts[:i])} holds a value, not a section")
        if part not in _field_names(cls):
            return Problem(".".join(parts[:i + 1]), _unknown_key_message(part, _field_names(cls), root))
        hint = _hints(cls)[part]
    return None


def top_mapping(data: Any, source: str) -> Mapping:
    if data is None:
        raise RecipeError(source, [("", "the recipe is empty; it needs at least inputs.format")])
    if not isinstance(data, Mapping):
        raise RecipeError(source, [("", f"expected a mapping of recipe sections at the top level, got {_got(data)}")])
    return data


# ---------------------------------------------------------------- the generic validator

@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.cache
def _fields(cls: type) -> tuple[dataclasses.Field, ...]:
    return tuple(f for f in dataclasses.fields(cls) if not f.metadata.get("internal"))


def _field_names(cls: type) -> list[str]:
    return [f.name for f in _fields(cls)]


def _union_args(hint: Any) -> tuple | None:
    return typing.get_args(hint) if typing.get_origin(hint) in (Union, types.UnionType) else None


def _strip_none(hint: Any) -> Any:
    """``X`` of ``X | None``; other hints unchanged."""
    args = _union_args(hint)
    if args and type(None) in args:
        rest = tuple(a for a in args if a is not type(None))
        return rest[0] if len(rest) == 1 else Union[rest]
    return hint


def _section_class(hint: Any) -> type | None:
    inner = _strip_none(hint)
    return inner if isinstance(inner, type) and dataclasses.is_dataclass(inner) else None


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _section(cls: type, data: Any, path: str, ctx: Context, values: dict | None = None) -> Any:
    """Validate one section's mapping into a Draft (or INVALID); auto defaults and checks are queued."""
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        ctx.report(path, f"expected a mapping, got {_got(data)}")
        return INVALID
    names = _field_names(cls)
    for key in data:
        if key not in names:
            ctx.report(_join(path, str(key)), _unknown_key_message(str(key), names, ctx.root_cls))
    values = {} if values is None else values
    for f in _fields(cls):
        _field(f, _hints(cls)[f.name], data, values, _join(path, f.name), ctx)
    return Draft(cls, values)


def _field(f: dataclasses.Field, hint: Any, data: Mapping, values: dict, path: str, ctx: Context) -> None:
    rules = f.metadata
    section = _section_class(hint)
    given = f.name in data and not (data[f.name] is None and (section or "auto" in rules))
    if given:
        values[f.name] = _constrained(_convert(hint, data[f.name], path, ctx), rules, hint, path, ctx)
    elif rules.get("required"):
        ctx.report(path, "required key is missing")
        values[f.name] = INVALID
    elif "only" in rules or "auto" in rules:
        values[f.name] = None
        ctx.deferred.append(lambda: _resolve_absent(f, section, values, path, ctx))
    elif section is not None:
        values[f.name] = _section(section, {}, path, ctx)
    else:
        values[f.name] = f.default_factory() if f.default is dataclasses.MISSING else f.default
    ctx.checks.append(lambda: _check_field(f, given, values, path, ctx))


def _applies(rule: tuple[str, tuple], values: dict) -> bool | None:
    """Whether an only=/required_unless= rule's sibling has one of the listed values; None when unknown."""
    sibling, allowed = rule
    value = values.get(sibling)
    return None if value is INVALID or value is None else value in allowed


def _resolve_absent(f: dataclasses.Field, section: type | None, values: dict, path: str, ctx: Context) -> None:
    rules = f.metadata
    if "only" in rules and not _applies(rules["only"], values):
        values[f.name] = None
    elif section is not None:
        values[f.name] = _section(section, {}, path, ctx)
    elif "auto" in rules:
        value = rules["auto"](values, ctx)
        values[f.name] = f.default if value is None else value
        if value is not None and hasattr(rules["auto"], "follows"):
            ctx.filled[path] = rules["auto"].follows


def _check_field(f: dataclasses.Field, given: bool, values: dict, path: str, ctx: Context) -> None:
    rules = f.metadata
    value = values[f.name]
    if given and value not in (None, INVALID) and "only" in rules and _applies(rules["only"], values) is False:
        sibling, allowed = rules["only"]
        ctx.report(path, f"only valid with {_sibling_path(path, sibling)} {' or '.join(map(repr, allowed))}, "
                         f"not {values[sibling]!r}")
        return
    if value is None and "required_unless" in rules and _applies(rules["required_unless"], values) is False:
        sibling = rules["required_unless"][0]
        ctx.report(path, f"required key is missing (needed with {_sibling_path(path, sibling)} {values[sibling]!r})")
        return
    if value is INVALID or value is None or "check" not in rules:
        return
    for item in rules["check"](value, values, ctx):
        suffix, message = item if isinstance(item, tuple) else ("", item)
        ctx.report(path + suffix, message)


def _sibling_path(path: str, sibling: str) -> str:
    return _join(path.rpartition(".")[0], sibling)


def _constrained(value: Any, rules: Mapping, hint: Any, path: str, ctx: Context) -> Any:
    """``value`` after the field's bounds, pattern and list rules; INVALID (reported) when it breaks one."""
    if value is INVALID or value is None:
        return value
    if "wildcard" in rules:
        mask, meaning = rules["wildcard"]
        if value == mask or (isinstance(value, tuple) and mask in value):
            return meaning
    message = _bounds_problem(value, rules) if isinstance(value, (int, float)) and not isinstance(value, bool) \
        else None
    if message is None and "pattern" in rules and isinstance(value, str) and not rules["pattern"][0].search(value):
        message = f"must be {rules['pattern'][1]}, got {value!r}"
    if message is None and isinstance(value, tuple):
        if len(value) < rules.get("min_items", 0):
            message = f"must list at least {rules['min_items']} item(s); leave it out or use null for the default"
        elif rules.get("unique"):
            repeats = [i for i, item in enumerate(value) if item in value[:i]]
            for i in repeats:
                ctx.report(f"{path}[{i}]", f"{value[i]!r} is listed twice")
            if repeats:
                return INVALID
    if message is not None:
        ctx.report(path, message)
        return INVALID
    if rules.get("canonical"):
        listed = next(m for m in (_union_args(hint) or (hint,)) if typing.get_origin(m) is tuple)
        order = typing.get_args(typing.get_args(listed)[0])
        value = tuple(sorted(value, key=order.index))
    return value


_COMPARISONS = {"ge": (">=", operator.ge), "gt": (">", operator.gt), "le": ("<=", operator.le),
                "lt": ("<", operator.lt)}


def _bounds_problem(value: float, rules: Mapping) -> str | None:
    limits = [(*_COMPARISONS[key], rules[key]) for key in _COMPARISONS if key in rules]
    if all(compare(value, bound) for _, compare, bound in limits):
        return None
    return f"must be {' and '.join(f'{op} {bound}' for op, _, bound in limits)}, got {value}"


def _convert(hint: Any, value: Any, path: str, ctx: Context) -> Any:
    """``value`` checked against (and converted to) type ``hint``; INVALID after reporting a mismatch."""
    if _union_args(hint):
        return _convert_union(hint, value, path, ctx)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return _section(hint, value, path, ctx)
    if typing.get_origin(hint) is tuple:
        if not isinstance(value, (list, tuple)):
            return _mismatch(hint, value, path, ctx)
        items = [_convert(typing.get_args(hint)[0], item, f"{path}[{i}]", ctx) for i, item in enumerate(value)]
        return INVALID if any(item is INVALID for item in items) else tuple(items)
    if typing.get_origin(hint) is Literal:
        if _accepts(hint, value) and value in typing.get_args(hint):
            return value
        return _mismatch(hint, value, path, ctx)
    if not _accepts(hint, value):
        return _mismatch(hint, value, path, ctx)
    try:
        return _SCALARS[hint].convert(value, path, ctx)
    except ValueError as err:
        ctx.report(path, str(err))
        return INVALID


def _convert_union(hint: Any, value: Any, path: str, ctx: Context) -> Any:
    members = [m for m in _union_args(hint) if _accepts(m, value)]
    if len(members) == 1:  # one member fits the value's shape: its own, more precise messages apply
        return _convert(members[0], value, path, ctx)
    for member in members:
        before = len(ctx.problems)
        result = _convert(member, value, path, ctx)
        if len(ctx.problems) == before:
            return result
        del ctx.problems[before:]
    return _mismatch(hint, value, path, ctx)


def _accepts(hint: Any, value: Any) -> bool:
    """Whether ``value`` has the Python shape ``hint`` reads (before content checks)."""
    if _union_args(hint):
        return any(_accepts(m, value) for m in _union_args(hint))
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return isinstance(value, Mapping)
    if typing.get_origin(hint) is tuple:
        return isinstance(value, (list, tuple))
    if typing.get_origin(hint) is Literal:
        return any(type(value) is type(option) for option in typing.get_args(hint))
    kinds = _SCALARS[hint].kinds
    return isinstance(value, kinds) and (bool in kinds or not isinstance(value, bool))


def _mismatch(hint: Any, value: Any, path: str, ctx: Context) -> Any:
    message = f"expected {_describe(hint)}, got {_got(value)}"
    options = [o for o in _literal_options(hint) if isinstance(o, str)]
    close = difflib.get_close_matches(value, options, n=1) if isinstance(value, str) else []
    ctx.report(path, message + (f"; did you mean {close[0]!r}?" if close else ""))
    return INVALID


def _literal_options(hint: Any) -> list:
    if _union_args(hint):
        return [o for m in _union_args(hint) for o in _literal_options(m)]
    return list(typing.get_args(hint)) if typing.get_origin(hint) is Literal else []


def _describe(hint: Any) -> str:
    if _union_args(hint):
        parts = [_describe(m) for m in _union_args(hint)]
        return ", ".join(parts[:-1]) + " or " + parts[-1]
    if typing.get_origin(hint) is Literal:
        return "one of " + ", ".join(map(repr, typing.get_args(hint)))
    if typing.get_origin(hint) is tuple:
        return "a list"
    if dataclasses.is_dataclass(hint):
        return "a mapping"
    return _SCALARS[hint].description


def _got(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, Mapping):
        return "a mapping"
    if isinstance(value, (list, tuple)):
        return "a list"
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _unknown_key_message(key: str, names: list[str], root: type) -> str:
    close = difflib.get_close_matches(key, names, n=1)
    if close:
        return f"unknown key; did you mean {close[0]!r}?"
    paths = schema_paths(root)
    leaves = sorted({p.rsplit(".", 1)[-1] for p in paths})
    elsewhere = [p for p in paths if p.rsplit(".", 1)[-1] == key] or \
        [p for p in paths if p.rsplit(".", 1)[-1] in difflib.get_close_matches(key, leaves, n=1)]
    if elsewhere:
        return f"unknown key; did you mean {elsewhere[0]!r}?"
    return f"unknown key; expected one of: {', '.join(names)}"


@functools.cache
def schema_paths(root: type) -> tuple[str, ...]:
    """Every dotted key of the section type ``root`` (a Recipe, or another file's), sections included, in
    declaration order."""
    return _paths_below(root, "")


def _paths_below(cls: type, prefix: str) -> tuple[str, ...]:
    paths: list[str] = []
    for f in _fields(cls):
        paths.append(_join(prefix, f.name))
        section = _section_class(_hints(cls)[f.name])
        if section is not None:
            paths.extend(_paths_below(section, paths[-1]))
    return tuple(paths)


def _to_float(value, path, ctx) -> float:
    if not math.isfinite(value):
        raise ValueError(f"must be a finite number, got {value}")
    return float(value)


def _to_path(value, path, ctx) -> Path:
    if not value.strip():
        raise ValueError("expected a path, got an empty string")
    return Path(os.path.abspath(ctx.base_dir / Path(value).expanduser()))


_URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+://")


def is_uri(location) -> bool:
    """True for a ``scheme://...`` Location (an object store), False for a local path (``C:\\`` and
    ``file://`` included)."""
    return isinstance(location, str) and bool(_URI.match(location)) and not location.startswith("file://")


def uri_problem(uri: str) -> str | None:
    """What is wrong with an object store URI (``scheme://bucket/prefix``), None when nothing: a URI without a
    bucket (``s3://``, ``s3:///x``) would otherwise become a local folder named ``s3:``."""
    bucket = uri.split("://", 1)[1].split("/", 1)[0]
    if not bucket:
        return f"{uri!r} names no bucket; expected {uri.split('://', 1)[0]}://bucket/prefix"
    return None


_ALMOST_URI = re.compile(r"^(s3|gs|gcs|hdfs|abfs|az):/?(?!/)", re.IGNORECASE)  # "s3:/bucket", "s3:bucket"


def _to_location(value, path, ctx) -> Path | str:
    if not is_uri(value.strip()):
        if _ALMOST_URI.match(value.strip()):
            raise ValueError(f"{value.strip()!r} looks like an object store URI missing a slash; expected "
                             f"{value.strip().split(':', 1)[0]}://bucket/prefix (a local folder: ./{value.strip()})")
        return _to_path(value, path, ctx)
    problem = uri_problem(value.strip())
    if problem:
        raise ValueError(problem)
    return value.strip().rstrip("/")


def _to_custom_reader(value, path, ctx) -> str:
    if not _CUSTOM_READER.match(value):
        raise ValueError(f"expected a custom reader 'package.module:function', got {value!r}")
    return value


def _to_json_mapping(value, path, ctx) -> dict:
    problems = list(_non_json(value, path))
    for where, what in problems:
        ctx.report(where, what)
    return INVALID if problems else copy.deepcopy(dict(value))


def _non_json(value: Any, path: str):
    if isinstance(value, Mapping):
        for key, item in value.items():
            if not isinstance(key, str):
                yield _join(path, str(key)), "keys must be strings"
            else:
                yield from _non_json(item, _join(path, key))
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            yield from _non_json(item, f"{path}[{i}]")
    elif isinstance(value, float) and not math.isfinite(value):
        yield path, f"must be a finite number, got {value}"
    elif value is not None and not isinstance(value, (str, int, float, bool)):
        yield path, f"expected a plain value (string, number, true/false, null, list or mapping), got {_got(value)}"


class _Scalar(NamedTuple):
    kinds: tuple[type, ...]  # the Python types that YAML gives for it (a bool is none of int or float)
    description: str  # in "expected <description>, got ..."
    convert: Callable[[Any, str, Context], Any]  # (value, path, ctx) -> value; ValueError is the message


def _same(value, path, ctx):
    return value


_SCALARS = {
    type(None): _Scalar((type(None),), "null", _same),
    bool: _Scalar((bool,), "true or false", _same),
    int: _Scalar((int,), "an integer", _same),
    float: _Scalar((int, float), "a number", _to_float),
    str: _Scalar((str,), "a string", _same),
    PathValue: _Scalar((str,), "a path", _to_path),
    Location: _Scalar((str,), "a path or a URI such as 's3://bucket/prefix'", _to_location),
    ByteSize: _Scalar((int, str), "a size (bytes, or a string such as '256MB')", lambda v, p, c: parse_size(v)),
    CustomReader: _Scalar((str,), "a custom reader 'package.module:function'", _to_custom_reader),
    JSONMapping: _Scalar((Mapping,), "a mapping", _to_json_mapping),
}


def _build(value: Any) -> Any:
    if isinstance(value, Draft):
        return value.cls(**{k: _build(v) for k, v in value.values.items()})
    return tuple(_build(v) for v in value) if isinstance(value, tuple) else value


def plain(value: Any, content_only: bool = False) -> Any:
    """JSON-able copy of a section tree; ``content_only`` drops fields marked content=False."""
    if isinstance(value, Section):
        return {f.name: plain(getattr(value, f.name), content_only) for f in _fields(type(value))
                if not (content_only and not f.metadata["content"])}
    if isinstance(value, (list, tuple)):
        return [plain(v, content_only) for v in value]
    if isinstance(value, Mapping):
        return {k: plain(v, content_only) for k, v in value.items()}
    return str(value) if isinstance(value, Path) else value
