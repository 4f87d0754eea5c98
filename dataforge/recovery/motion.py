"""Collision-aware motion of a cylindrical agent in a scene mesh, by ray casts (open3d / Embree).

The agent (``recipe.AgentConfig``) is a vertical cylinder of ``radius_m`` and ``height_m`` standing on the floor.
Geometry blocks it where it comes closer than ``radius_m`` horizontally at a height above ``max_climb_m`` over its
feet and up to its head (anything lower is a step it climbs onto). The floor under the agent comes from a ray
cast down from ``max_climb_m`` above its feet: a move that finds no floor within ``max_climb_m`` of its height (a
drop into nothing) or climbs or drops more than ``max_climb_m`` between two samples is blocked. A blocked forward
step stays put, or slides along the obstacle when ``slide`` is set, like Habitat's agent without and with sliding.
Turning never collides. All queries are vectorised over agents and samples.
"""
from __future__ import annotations

import math
import weakref
from typing import NamedTuple

import numpy as np
import open3d as o3d

from dataforge.actions import FORWARD, LEFT, RIGHT, STOP
from dataforge.geometry import Pose
from dataforge.recipe import AgentConfig
from dataforge.scenes import Scene

HEIGHT_SPACING = 0.1   # metres between the heights at which clearance is measured
BISECTIONS = 6         # halvings that locate the contact point of a blocked step (to ~1 mm)
TOLERANCE = 1e-5       # metres of float32 noise allowed in clearance and height comparisons
MAX_SLOPE_DEG = 45.0   # steepest surface the body stands on (habitat-sim's NavMeshSettings.agent_max_slope)
# the axes and the cube's diagonals, for telling a point inside geometry from one in free space
PROBE_DIRECTIONS = np.vstack([np.vstack([np.eye(3), -np.eye(3)]),
                              np.array(np.meshgrid(*[[-1.0, 1.0]] * 3)).reshape(3, -1).T / math.sqrt(3)])
PROBE_REACH_M = 0.5    # how near the backs of surfaces around a camera inside a mesh are
# where rays straight down start around a camera, in body radii: the axis and four points half a radius off
DOWN_OFFSETS = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.0, -0.5]])
# metres a pose's feet may be under the floor (habitat's navmesh follows the surface within 0.2 m, its
# detail_sample_max_error, and runs under stair nosings) before the floor counts as above its knees
FLOOR_SLACK_M = 0.2
LAYER_GAP = 1e-3       # metres below a surface that the search for the next one down starts


def body_heights(body: AgentConfig) -> np.ndarray:
    """(H,) heights above the feet at which ``body`` meets geometry, from ``max_climb_m`` to ``height_m``, at
    most HEIGHT_SPACING apart."""
    count = math.ceil((body.height_m - body.max_climb_m) / HEIGHT_SPACING - 1e-9) + 1
    return np.linspace(body.max_climb_m, body.height_m, count)


class Sweep(NamedTuple):
    """Straight moves of N agents, sampled along the way.

    clear: (N,) bool, nothing blocks the whole move. end: (N, 3) the end point on the floor (where clear).
    free: (N,) fraction of the move to the last sample before the first blocked one (0 = none), blocked:
    (N,) fraction at that first blocked sample (nan where clear), obstacle: (N, 3) the nearest geometry at
    it when geometry blocked it, nan when it is clear or the floor blocked it.
    free_floor: (N,) floor height at the ``free`` fraction.
    """

    clear: np.ndarray
    end: np.ndarray
    free: np.ndarray
    blocked: np.ndarray
    obstacle: np.ndarray
    free_floor: np.ndarray


class Collider:
    """Clearance, floor heights and collision-checked motion of ``body`` in ``scene``.

    The ray-casting structure is built once per scene and shared by every Collider of it. ``threads``: CPU
    threads per query (0 = all cores; the default 1 suits builds, which run one worker per core).
    """

    def __init__(self, scene: Scene, body: AgentConfig = AgentConfig(), threads: int = 1):
        self.scene, self.body = scene, body
        self.threads = int(threads)
        self._scene = raycasting_scene(scene)
        self._heights = body_heights(body)

    # ------------------------------------------------------------------ queries

    def clearance(self, positions) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal distance (N,) metres from each agent's axis to the nearest geometry at body height
        (inf where the nearest geometry at every sampled height is below the climb height or above the head),
        and that geometry point (N, 3) (nan where inf). ``positions`` (N, 3) are the agents' feet."""
        feet = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        queries = feet[:, None, :] + self._heights[None, :, None] * np.array([0.0, 1.0, 0.0])
        closest = self._scene.compute_closest_points(
            o3d.core.Tensor(queries.reshape(-1, 3).astype(np.float32)), nthreads=self.threads)["points"]
        closest = closest.numpy().astype(np.float64).reshape(queries.shape)
        offset = closest - feet[:, None, :]
        in_body = (offset[..., 1] > self.body.max_climb_m + TOLERANCE) & (offset[..., 1] <= self.body.height_m)
        distance = np.where(in_body, np.hypot(offset[..., 0], offset[..., 2]), np.inf)
        nearest = distance.argmin(axis=1)
        rows = np.arange(len(feet))
        found = distance[rows, nearest]
        return found, np.where(np.isfinite(found)[:, None], closest[rows, nearest], np.nan)

    def fits(self, feet) -> np.ndarray:
        """(N,) bool: the body standing at each of ``feet`` (N, 3) has no geometry nearer its axis than
        ``radius_m`` (``clearance`` >= radius). Where nothing is inside the sphere around the body's
        cylinder one distance query tells; ``clearance`` is asked only elsewhere (near walls)."""
        feet = np.asarray(feet, dtype=np.float64).reshape(-1, 3)
        body = self.body
        middle = feet + [0.0, (body.max_climb_m + body.height_m) / 2, 0.0]
        reach = math.hypot(body.radius_m, (body.height_m - body.max_climb_m) / 2)
        distance = self._scene.compute_distance(o3d.core.Tensor(middle.astype(np.float32)),
                                                nthreads=self.threads).numpy()
        fits = distance > reach + TOLERANCE
        near = np.flatnonzero(~fits)
        fits[near] = self.clearance(feet[near])[0] >= body.radius_m - TOLERANCE
        return fits

    def floor_heights(self, points) -> np.ndarray:
        """(N,) height of the floor under each point (N, 3) within ``max_climb_m`` above or below it, nan where
        there is none."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        lift = self.body.max_climb_m + 1e-3
        rays = np.zeros((len(points), 6), np.float32)
        rays[:, :3] = points + [0.0, lift, 0.0]
        rays[:, 4] = -1.0
        t = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.threads)["t_hit"].numpy()
        return np.where(t <= 2.0 * lift, points[:, 1] + lift - t, np.nan)

    def floor_layers(self, columns, top: float, max_slope_deg: float = MAX_SLOPE_DEG) \
            -> tuple[np.ndarray, np.ndarray]:
        """Every surface the body could stand on in each vertical column ``columns`` (N, 2) (x, z), from
        height ``top`` down: (M,) the column index and (M,) the height of each, columns in order and each
        column's surfaces top down. A surface counts when it faces up (by its winding, as Recast reads it:
        the top of a ceiling is no floor), no steeper than ``max_slope_deg``, and the next surface above it
        in the column (the underside of a slab, a table top) is at least ``height_m`` higher, as Recast
        marks walkable spans; ``clearance`` then says whether the body fits there."""
        columns = np.asarray(columns, dtype=np.float64).reshape(-1, 2)
        origins = np.stack([columns[:, 0], np.full(len(columns), top), columns[:, 1]], axis=1)
        active = np.arange(len(columns))
        above = np.full(len(columns), np.inf)
        found_column, found_height = [], []
        while active.size:
            rays = np.zeros((active.size, 6), np.float32)
            rays[:, :3] = origins[active]
            rays[:, 4] = -1.0
            hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.threads)
            t = hit["t_hit"].numpy().astype(np.float64)
            upright = hit["primitive_normals"].numpy()[:, 1] >= math.cos(math.radians(max_slope_deg))
            hits = np.isfinite(t)
            active, t, upright = active[hits], t[hits], upright[hits]
            height = origins[active, 1] - t
            keep = upright & (above[active] - height >= self.body.height_m - TOLERANCE)
            found_column.append(active[keep])
            found_height.append(height[keep])
            above[active] = height
            origins[active, 1] = height - LAYER_GAP  # below the surface, and any triangle sharing the edge hit
        column, height = np.concatenate(found_column), np.concatenate(found_height)
        order = np.lexsort((-height, column))
        return column[order], height[order]

    def inside_geometry(self, cameras, above_feet_m: float) -> np.ndarray:
        """(N,) bool: each camera (N, 3), ``above_feet_m`` over the feet of its body, is inside the scene's
        geometry, under all of it, or over feet that stand inside geometry: at least half the
        PROBE_DIRECTIONS rays from it meet the back of a surface within PROBE_REACH_M (inside a closed mesh;
        the reach keeps a scene whose triangles all face away, seen from the room, from counting), or none
        of the DOWN_OFFSETS rays straight down meets anything (under everything: a crack in a mesh lets one
        through, not five), or every one meets a surface on the body's axis more than ``max_climb_m`` plus
        FLOOR_SLACK_M over the feet (the body keeps that free wherever it stands). Such a camera renders the
        inside of a mesh or the underside of a floor, never a view from where the agent stands."""
        cameras = np.asarray(cameras, dtype=np.float64).reshape(-1, 3)
        around = np.concatenate(np.broadcast_arrays(cameras[:, None, :], PROBE_DIRECTIONS[None]), axis=2)
        down = np.concatenate(np.broadcast_arrays(cameras[:, None, :] + self.body.radius_m * DOWN_OFFSETS,
                                                  np.array([0.0, -1.0, 0.0])), axis=2)
        rays = np.concatenate([around, down], axis=1).reshape(-1, 6).astype(np.float32)
        hit = self._scene.cast_rays(o3d.core.Tensor(rays), nthreads=self.threads)
        t = hit["t_hit"].numpy().astype(np.float64).reshape(len(cameras), -1)
        normals = hit["primitive_normals"].numpy().reshape(*t.shape, 3)[:, :len(PROBE_DIRECTIONS)]
        t_around, t_down = t[:, :len(PROBE_DIRECTIONS)], t[:, len(PROBE_DIRECTIONS):]
        facing = np.einsum("npk,pk->np", normals, PROBE_DIRECTIONS)
        backs = ((t_around <= PROBE_REACH_M) & (facing > 0)).sum(axis=1)
        floor = np.where(np.isfinite(t_down), t_down, -np.inf).max(axis=1)   # the farthest: nearest the feet
        knees = above_feet_m - self.body.max_climb_m - FLOOR_SLACK_M
        return (2 * backs >= len(PROBE_DIRECTIONS)) | ~np.isfinite(floor) | (floor < knees - TOLERANCE)

    def line_of_sight(self, starts, ends) -> np.ndarray:
        """(N,) bool: rays from ``starts`` (N, 3) to ``ends`` (N, 3) at every body height hit nothing. A quick
        necessary condition for :meth:`sweep` being clear."""
        starts, ends = (a.reshape(-1, 3) for a in np.broadcast_arrays(np.asarray(starts, np.float64),
                                                                       np.asarray(ends, np.float64)))
        lift = self._heights[None, :, None] * np.array([0.0, 1.0, 0.0])
        rays = np.concatenate(np.broadcast_arrays(starts[:, None, :] + lift, (ends - starts)[:, None, :]), axis=2)
        t = self._scene.cast_rays(o3d.core.Tensor(rays.reshape(-1, 6).astype(np.float32)),
                                  nthreads=self.threads)["t_hit"].numpy()
        return (t.reshape(len(starts), len(self._heights)) >= 1.0).all(axis=1)

    def sweep(self, starts, ends, spacing: float | None = None, climb_run: float | None = None) -> Sweep:
        """Move N agents in straight lines from ``starts`` (N, 3) (feet on the floor) toward ``ends`` (N, 3),
        sampled at most ``spacing`` metres apart (default half the radius, so nothing thinner than the agent
        slips between samples). The floor is looked for around the height interpolated between start and
        end; give the start's height as the end's when the floor ahead is unknown.

        A sample is blocked when it finds no floor, the floor changes by more than ``max_climb_m`` since the
        previous sample (or, with ``climb_run``, over the last ``climb_run`` metres, so that a long line is
        walkable in steps of that length), or geometry is nearer than the radius (or than the start's own
        clearance, so an agent that starts touching something may still move away from it).
        """
        starts, ends = np.broadcast_arrays(np.asarray(starts, np.float64).reshape(-1, 3),
                                           np.asarray(ends, np.float64).reshape(-1, 3))
        spacing = self.body.radius_m / 2 if spacing is None else spacing
        lengths = np.hypot(*(ends - starts)[:, [0, 2]].T)
        counts = np.maximum(np.ceil(lengths / spacing - 1e-9), 1).astype(np.int64)
        line = np.repeat(np.arange(len(starts)), counts)
        first = np.cumsum(counts) - counts
        index = np.arange(line.size) - first[line]
        fraction = (index + 1) / counts[line]
        points = starts[line] + fraction[:, None] * (ends - starts)[line]
        floors = self.floor_heights(points)
        previous = np.where(index == 0, starts[line, 1], np.roll(floors, 1))
        ok, obstacle = self._standable(points, floors, previous, self._limit(starts)[line])
        if climb_run is not None:
            lag = np.floor(climb_run / np.maximum(lengths / counts, 1e-9) + 1e-9).astype(np.int64)
            back = index - np.maximum(lag, 1)[line]
            run_start = np.where(back < 0, starts[line, 1], floors[first[line] + np.maximum(back, 0)])
            ok &= np.abs(floors - run_start) <= self.body.max_climb_m + TOLERANCE
        blocked_at = _first_false(ok, first, counts)            # sample index, -1 where all are ok
        clear = blocked_at < 0
        last = first + counts - 1
        end = points[last].copy()
        end[:, 1] = floors[last]
        free_index = np.where(clear, last, blocked_at - 1)
        starts_free = free_index < first
        free = np.where(starts_free, 0.0, fraction[np.maximum(free_index, 0)])
        free_floor = np.where(starts_free, starts[:, 1], floors[np.maximum(free_index, 0)])
        blocked = np.where(clear, np.nan, fraction[np.maximum(blocked_at, 0)])
        obstacle_at = np.where(clear[:, None], np.nan, obstacle[np.maximum(blocked_at, 0)])
        return Sweep(clear, end, free, blocked, obstacle_at, free_floor)

    # ------------------------------------------------------------------ motion

    def forward(self, positions, yaws, step: float) -> np.ndarray:
        """(N, 3) where N agents at ``positions`` (N, 3) facing ``yaws`` (N,) radians end up after one forward
        step of ``step`` metres: the full step, else the slide along the obstacle (``body.slide``), else
        where they were."""
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        yaws = np.asarray(yaws, dtype=np.float64).reshape(-1)
        ends = positions + step * np.stack([-np.sin(yaws), np.zeros_like(yaws), -np.cos(yaws)], axis=1)
        ends[:, 1] = positions[:, 1]
        sweep = self.sweep(positions, ends)
        moved = np.where(sweep.clear[:, None], sweep.end, positions)
        blocked = np.flatnonzero(~sweep.clear)
        if self.body.slide and blocked.size:
            moved[blocked] = self._slide(positions[blocked], ends[blocked], Sweep(*(a[blocked] for a in sweep)))
        return moved

    def step(self, pose: Pose, action: int, forward_step: float, turn_deg: float) -> Pose:
        """The pose after one primitive ``action`` (STOP keeps the pose)."""
        if action == FORWARD:
            return Pose(self.forward(pose.position[None], [pose.yaw], forward_step)[0], pose.yaw)
        if action in (LEFT, RIGHT):
            return Pose(pose.position, pose.yaw + math.radians(turn_deg if action == LEFT else -turn_deg))
        if action == STOP:
            return pose
        raise ValueError(f"unknown action id {action}")

    # ------------------------------------------------------------------ internals

    def _limit(self, feet: np.ndarray) -> np.ndarray:
        """(N,) clearance a move from ``feet`` must keep: the radius, or less for an agent already nearer."""
        start, _ = self.clearance(feet)
        radius = self.body.radius_m
        return np.where(start >= radius - TOLERANCE, radius, start) - TOLERANCE

    def _standable(self, points, floors, previous_floors, limits) -> tuple[np.ndarray, np.ndarray]:
        """(M,) bool whether an agent fits on the floor at each sample, and (M, 3) the geometry that blocks it
        (nan where the floor does, or nothing)."""
        has_floor = np.isfinite(floors)
        ok = has_floor & (np.abs(floors - previous_floors) <= self.body.max_climb_m + TOLERANCE)
        obstacle = np.full(points.shape, np.nan)
        if ok.any():
            feet = points[ok].copy()
            feet[:, 1] = floors[ok]
            distance, nearest = self.clearance(feet)
            hit = distance < limits[ok]
            index = np.flatnonzero(ok)
            obstacle[index[hit]] = nearest[hit]
            ok[index[hit]] = False
        return ok, obstacle

    def _slide(self, starts, ends, sweep: Sweep) -> np.ndarray:
        """(N, 3) ends of blocked steps that slide: up to the contact point, then along the obstacle."""
        limits = self._limit(starts)
        low, high, low_floor, obstacle = sweep.free, sweep.blocked, sweep.free_floor, sweep.obstacle
        for _ in range(BISECTIONS):
            middle = (low + high) / 2
            points = starts + middle[:, None] * (ends - starts)
            floors = self.floor_heights(points)
            ok, hit = self._standable(points, floors, low_floor, limits)
            low, low_floor = np.where(ok, middle, low), np.where(ok, floors, low_floor)
            high = np.where(ok, high, middle)
            obstacle = np.where((~ok & np.isfinite(hit[:, 0]))[:, None], hit, obstacle)
        contact = starts + low[:, None] * (ends - starts)
        contact[:, 1] = low_floor
        walls = np.flatnonzero(np.isfinite(obstacle[:, 0]))  # a step blocked by the floor does not slide
        away = (contact[walls] - obstacle[walls])[:, [0, 2]]
        normal = away / np.linalg.norm(away, axis=1, keepdims=True)
        rest = (ends[walls] - contact[walls])[:, [0, 2]]
        into = np.minimum(np.einsum("ij,ij->i", rest, normal), 0.0)
        along = rest - into[:, None] * normal
        moving = np.linalg.norm(along, axis=1) > 1e-3
        slides, along = walls[moving], along[moving]
        if slides.size:
            targets = contact[slides].copy()
            targets[:, [0, 2]] += along
            slid = self.sweep(contact[slides], targets)
            contact[slides] = np.where(slid.clear[:, None], slid.end, contact[slides])
        return contact


def walk(collider: Collider, start: Pose, actions, forward_step: float, turn_deg: float) -> list[Pose]:
    """The pose before each of ``actions`` of an agent moving with ``collider`` from ``start`` (its feet put
    on the floor under it): FORWARD steps over the walkable surface (climbing, sliding or blocked as the body
    is), LEFT and RIGHT turn, looks and STOP keep the body where it is, as habitat's agent follows its
    navmesh. ValueError when no floor is within ``max_climb_m`` under the start."""
    floor = collider.floor_heights(start.position[None])[0]
    if not np.isfinite(floor):
        raise ValueError(f"no floor within {collider.body.max_climb_m:g} m under the start "
                         f"({', '.join(f'{v:.2f}' for v in start.position)}) for the agent to stand on")
    pose = Pose(np.array([start.position[0], floor, start.position[2]]), start.yaw)
    poses = [pose]
    for action in list(actions)[:-1]:
        pose = collider.step(pose, action, forward_step, turn_deg) if action in (FORWARD, LEFT, RIGHT) else pose
        poses.append(pose)
    return poses


def _first_false(ok: np.ndarray, first: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """(N,) index of the first False in each run ``ok[first[i]:first[i] + counts[i]]``, -1 where none."""
    bad = np.flatnonzero(~ok)
    if bad.size == 0:
        return np.full(len(first), -1, dtype=np.int64)
    runs = np.searchsorted(first, bad, side="right") - 1
    result = np.full(len(first), -1, dtype=np.int64)
    unique_runs, where = np.unique(runs, return_index=True)
    result[unique_runs] = bad[where]
    return result


_SCENES: list[tuple[weakref.ref, o3d.t.geometry.RaycastingScene]] = []
_SCENE_CACHE_SIZE = 2


def raycasting_scene(scene: Scene) -> o3d.t.geometry.RaycastingScene:
    """The open3d ray-casting structure of ``scene``'s parts, built once per Scene object (the last two are
    kept, as scenes.get_scene keeps two scenes)."""
    for ref, built in _SCENES:
        if ref() is scene:
            return built
    built = o3d.t.geometry.RaycastingScene()
    for part in scene.parts:
        built.add_triangles(o3d.core.Tensor(np.ascontiguousarray(part.vertices, dtype=np.float32)),
                            o3d.core.Tensor(np.ascontiguousarray(part.faces, dtype=np.uint32)))
    _SCENES.insert(0, (weakref.ref(scene), built))
    del _SCENES[_SCENE_CACHE_SIZE:]
    return built
