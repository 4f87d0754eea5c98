"""``read_episodes(format, path, **options)``: one entry point for every trajectory format.

``format`` is a built-in name ("r2r_ce", "rxr_ce", "jsonl") or the import path of a custom reader,
``"package.module:function"``, called as ``function(path, **options)`` and expected to yield Episodes.
"""
from __future__ import annotations

import importlib
import inspect
from collections.abc import Callable, Iterable, Iterator

from dataforge.errors import InputError
from dataforge.trajectories.episode import Episode
from dataforge.trajectories.jsonl import read_jsonl
from dataforge.trajectories.r2r_ce import read_r2r_ce
from dataforge.trajectories.rxr_ce import read_rxr_ce

READERS: dict[str, Callable[..., Iterable[Episode]]] = {
    "r2r_ce": read_r2r_ce,
    "rxr_ce": read_rxr_ce,
    "jsonl": read_jsonl,
}


def read_episodes(format: str, path, **options) -> Iterator[Episode]:
    """Stream the episodes at ``path`` read by the reader ``format`` with keyword ``options``."""
    reader = resolve_reader(format)
    try:
        inspect.signature(reader).bind(path, **options)
    except TypeError as err:
        raise InputError("", "options", f"reader {format!r} does not take these options: {err}") from None
    except ValueError:  # no signature to check (a builtin): let the call itself complain
        pass
    episodes = reader(path, **options)
    if not isinstance(episodes, Iterable):
        raise InputError("", "format", f"reader {format!r} returned {type(episodes).__name__}, not episodes")
    return only_episodes(episodes, format)


def resolve_reader(format: str) -> Callable[..., Iterable[Episode]]:
    """The reader function named by ``format``: a built-in name or ``"package.module:function"``."""
    if not isinstance(format, str) or ":" not in format:
        if format in READERS:
            return READERS[format]
        raise InputError("", "format", f"unknown format {format!r}; expected one of {sorted(READERS)} or "
                                       "'package.module:function'")
    module_name, _, function_name = format.partition(":")
    try:
        module = importlib.import_module(module_name)
    except Exception as err:  # the user's module: any import failure is a bad format value
        raise InputError("", "format", f"cannot import {module_name!r}: {type(err).__name__}: {err}") from None
    reader = getattr(module, function_name, None)
    if not callable(reader):
        raise InputError("", "format", f"{module_name!r} has no function {function_name!r}")
    return reader


def only_episodes(episodes: Iterable, format: str) -> Iterator[Episode]:
    for episode in episodes:
        if not isinstance(episode, Episode):
            raise InputError("", "format", f"reader {format!r} yielded {type(episode).__name__}, not Episode")
        yield episode
