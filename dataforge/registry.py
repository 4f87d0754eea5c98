"""Named plugins (renderers, exporters): the built-ins, the names a program registers, and the entry points
of installed packages, resolved in that order: a registered name overrides a built-in or an entry point."""
from __future__ import annotations

from importlib import import_module, metadata
from typing import Any, Mapping

from .errors import InputError


class Registry:
    """The plugins of one entry-point ``group``; a target is an object or its "module:attribute" path."""

    def __init__(self, group: str, builtins: Mapping[str, str], field: str, kind: str):
        self.group = group
        self.builtins = dict(builtins)
        self.registered: dict[str, Any] = {}
        self.field = field  # the recipe key or argument that names a plugin, for errors
        self.kind = kind

    def register(self, name: str, target: Any) -> None:
        self.registered[name] = target

    def names(self) -> list[str]:
        """Sorted names of every plugin that ``load`` accepts."""
        return sorted(set(self.registered) | set(self.builtins) | set(self._entry_points()))

    def load(self, name: str) -> Any:
        """The plugin registered as ``name``, its module imported; InputError for an unknown name."""
        target = self.registered.get(name) or self.builtins.get(name)
        if target is None:
            entry_point = self._entry_points().get(name)
            if entry_point is None:
                raise InputError("", self.field, f"unknown {self.kind} {name!r}; available: " + ", ".join(self.names()))
            return entry_point.load()
        if isinstance(target, str):
            module, _, attribute = target.partition(":")
            return getattr(import_module(module), attribute)
        return target

    def _entry_points(self) -> dict[str, metadata.EntryPoint]:
        return {ep.name: ep for ep in metadata.entry_points(group=self.group)}
