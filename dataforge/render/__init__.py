"""Renderer protocol and registry.

A renderer is created for one ``Scene`` and turns batches of pinhole ``View``s into RGB and metric depth:

    renderer = create_renderer("raycast", scene)
    rgb, depth = renderer.render(views)   # (N, H, W, 3) uint8 RGB, (N, H, W) float32 z-depth in metres

Depth is z-depth (distance along the camera's optical axis), 0.0 where a ray hits nothing. All views of one
call share one ``Camera``. Backends that can cast arbitrary rays (needed for a directly ray-cast equirect
panorama) also implement ``cast_rays``; see ``RayCaster``.

Backends register by name: the built-ins ("raycast", the default, "pybullet", "gl" and "warp"), any third-party package that
declares an entry point in the group ``dataforge.renderers`` (``name = "package.module:RendererClass"``), and
``register_renderer`` calls. ``create_renderer(name, scene, **settings)`` passes the settings (a recipe's
``renderer.settings``) to the backend's constructor, e.g. ``threads=2`` for raycast.

Two optional members tell where and on what a backend renders (the built-ins have both):
``check_available()``, a classmethod, returns the ``device`` string the backend would use and raises InputError
(one line naming the backend and what to install) when it cannot start here (parameters it takes, such as the
warp backend's ``device``, get the recipe's settings of those names); it is cheap and leaves nothing
behind, so a build calls it (through ``check_renderer``) before any episode work. ``device``, a property, names
what renders, e.g. "open3d-embree cpu" or an OpenGL renderer string: results differ in bytes between backends
and between devices, so a dataset records it.
"""
from __future__ import annotations

import inspect
from typing import Any, Callable, Mapping, Protocol, Sequence, Union, runtime_checkable

import numpy as np

from ..errors import InputError
from ..registry import Registry
from ..geometry import Camera, View
from ..scenes import Scene

ENTRY_POINT_GROUP = "dataforge.renderers"


@runtime_checkable
class Renderer(Protocol):
    """What a backend implements. ``__init__(scene, **settings)`` builds whatever it needs for the scene."""

    name: str

    def render(self, views: Sequence[View]) -> tuple[np.ndarray, np.ndarray]:
        """RGB (N, H, W, 3) uint8 and z-depth (N, H, W) float32 metres (0 = no hit) for views of one camera."""
        ...

    def close(self) -> None:
        """Release native resources; the renderer is unusable afterwards."""
        ...

    # Optional: ``@classmethod check_available(cls) -> str`` and ``@property device -> str`` (see above), and
    # ``fork_safe = False`` for a backend whose native library hangs in a worker forked from a process that used it
    # (local workers are then spawned).


@runtime_checkable
class RayCaster(Protocol):
    """Optional capability: shade arbitrary world rays."""

    def cast_rays(self, origins: np.ndarray, directions: np.ndarray,
                  spread: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """origins, directions (..., 3) float32 world frame -> RGB (..., 3) uint8 and hit parameter t (...)
        float32 in units of the direction's length (metres for unit directions), 0 = no hit.

        ``spread`` (a backend that does not filter textures may leave the parameter out): each ray's cone
        width per unit of t, the angular size in radians of the pixel it stands for when directions are unit
        vectors; a backend with texture level of detail picks mip levels from it, 0 meaning full resolution.
        """
        ...


def cast_pixel_rays(caster: RayCaster, origins: np.ndarray, directions: np.ndarray,
                    spread: float) -> tuple[np.ndarray, np.ndarray]:
    """``caster.cast_rays`` of rays standing for pixels of angular size ``spread``, passed on when the backend's
    ``cast_rays`` takes a ``spread``."""
    if "spread" in inspect.signature(caster.cast_rays).parameters:
        return caster.cast_rays(origins, directions, spread=spread)
    return caster.cast_rays(origins, directions)


def shared_camera(views: Sequence[View]) -> Camera:
    """The one ``Camera`` of a render call's views; ValueError when there are no views or several cameras."""
    if not views:
        raise ValueError("render() needs at least one view")
    camera = views[0].camera
    if any(view.camera != camera for view in views):
        raise ValueError("all views of one render() call must share one Camera")
    return camera


Factory = Callable[..., Renderer]

_RENDERERS = Registry(ENTRY_POINT_GROUP, {
    "raycast": "dataforge.render.raycast:RaycastRenderer",
    "pybullet": "dataforge.render.pybullet_backend:PybulletRenderer",
    "gl": "dataforge.render.gl:GLRenderer",
    "warp": "dataforge.render.warp_backend:WarpRenderer",
}, field="renderer.name", kind="renderer")


def register_renderer(name: str, factory: Union[Factory, str]) -> None:
    """Make ``factory`` (a class or callable ``factory(scene, **settings)``, or its "module:attribute" path)
    available as ``name``, overriding any built-in or entry point of that name."""
    _RENDERERS.register(name, factory)


def available_renderers() -> list[str]:
    """Sorted names of every renderer that ``create_renderer`` accepts."""
    return _RENDERERS.names()


def create_renderer(name: str, scene: Scene, **settings) -> Renderer:
    """The renderer ``name`` built for ``scene`` with backend ``settings`` (e.g. ``threads=2`` for raycast).

    Raises InputError (see ``check_renderer_settings``) for an unknown name or a setting the backend does not take.
    """
    factory = renderer_factory(name)
    _check_settings(name, factory, settings)
    return factory(scene, **settings)


def check_renderer_settings(name: str, settings: Mapping[str, Any]) -> None:
    """Check a recipe's ``renderer.name`` and ``renderer.settings`` against the backend's factory without creating
    a renderer (the backend's module is imported). Raises InputError with field ``renderer.name`` for an unknown
    name and ``renderer.settings.<key>`` for a setting the factory does not take."""
    _check_settings(name, renderer_factory(name), settings)


def check_renderer(name: str, settings: Mapping[str, Any] | None = None) -> str:
    """The device string of renderer ``name`` if it can start here ("" for a backend without
    ``check_available``); InputError (one line naming the backend and the missing package) otherwise.
    ``settings``: the recipe's ``renderer.settings``, of which those that ``check_available`` takes as
    parameters are passed on (e.g. the warp backend's ``device``)."""
    check = getattr(renderer_factory(name), "check_available", None)
    if check is None:
        return ""
    taken = inspect.signature(check).parameters
    return check(**{key: value for key, value in (settings or {}).items() if key in taken})


def renderer_factory(name: str) -> Factory:
    """The class (or factory) registered as ``name``, its module imported; InputError for an unknown name."""
    return _RENDERERS.load(name)


def _check_settings(name: str, factory: Factory, settings: Mapping[str, Any]) -> None:
    parameters = list(inspect.signature(factory).parameters.values())[1:]  # the first one takes the scene
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return
    accepted = [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    for key in settings:
        if key not in accepted:
            raise InputError("", f"renderer.settings.{key}", f"renderer {name!r} has no setting {key!r}; it "
                             "accepts: " + (", ".join(accepted) or "no settings"))
