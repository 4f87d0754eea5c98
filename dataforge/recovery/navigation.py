"""The walkable surface of a scene as a graph of floor cells on every level, and geodesic distances over it.

    grid = NavGrid.for_scene(scene, agent)          # agent: recipe.AgentConfig; built once per scene and body
    grid.geodesic_distance(start, goal)             # metres over the floor, math.inf when unreachable
    grid.path(start, goal)                          # (N, 3) points on the floor, the first and last snapped
    grid.snap(points), grid.floor_heights(points)   # the nearest free cell; the floor under each point

Cells lie CELL_M apart in x and z over the scene's bounds. Each (x, z) column holds a cell on every surface
the body can stand on (``Collider.floor_layers``: rays cast down through all layers, surfaces facing up no
steeper than 45 degrees with the body's height of headroom), free where the body's cylinder fits
(``Collider.fits``).
Free cells of 8-connected neighbouring columns are linked where their heights differ by at most
``max_climb_m`` (so treads of a stair link, a floor and the ceiling below it do not), weighted by the 3-D
distance between them. Distances are Dijkstra's over that graph (scipy.sparse.csgraph), then the route is
pulled taut where a straight line stays on free cells (no climb over ``max_climb_m`` between samples), so a
geodesic is the length of a taut path, as habitat-sim's string-pulled navmesh path is. See
docs/navigation.md for how it differs from habitat's navmesh.
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from dataforge.recipe import AgentConfig
from dataforge.recovery.motion import TOLERANCE, Collider
from dataforge.scenes import Scene

CELL_M = 0.05            # metres between cells (habitat-sim's NavMeshSettings.cell_size)
CLEARANCE_BATCH = 65536  # cells whose clearance is measured at once (bounds the query's memory)
LINE_SAMPLE_M = CELL_M / 2  # metres between the samples of a straight line checked for walking
GOAL_CACHE = 8           # Dijkstra trees kept per grid, by goal cell


@dataclass(eq=False)
class NavGrid:
    """Free floor cells of a scene for one body.

    cells: (C, 3) floor points of the free cells; layers: (X*Z, L) the cells of each (x, z) column (flat
    index ``ix * shape[1] + iz``) top down, -1 past the last; origin: (2,) the (x, z) of column (0, 0);
    graph: (C, C) metres between linked cells (each pair once).
    """

    body: AgentConfig
    origin: np.ndarray
    shape: tuple[int, int]
    cells: np.ndarray
    layers: np.ndarray
    graph: csr_matrix
    _trees: dict = field(default_factory=dict, repr=False)
    _kdtree: cKDTree | None = field(default=None, repr=False)
    _components: np.ndarray | None = field(default=None, repr=False)

    # ------------------------------------------------------------------ construction

    @classmethod
    def for_scene(cls, scene: Scene, body: AgentConfig = AgentConfig(), threads: int = 1) -> NavGrid:
        """The grid of ``scene`` for ``body``, built once per Scene object and body (the last two scenes are
        kept, as ``scenes.get_scene`` keeps two) with ``threads`` ray-casting threads (0 = all cores)."""
        for ref, grids in _GRIDS:
            if ref() is scene:
                break
        else:
            grids = {}
            _GRIDS.insert(0, (weakref.ref(scene), grids))
            del _GRIDS[_GRID_CACHE_SIZE:]
        if body not in grids:
            grids[body] = cls.build(Collider(scene, body, threads), scene.bounds)
        return grids[body]

    @classmethod
    def build(cls, collider: Collider, bounds: np.ndarray) -> NavGrid:
        """The grid of ``collider``'s scene and body over ``bounds`` (2, 3) metres."""
        low, high = bounds[0, [0, 2]], bounds[1, [0, 2]]
        shape = tuple(int(n) for n in np.floor((high - low) / CELL_M + 1e-9).astype(int) + 1)
        ix, iz = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
        columns_xz = low + CELL_M * np.stack([ix.ravel(), iz.ravel()], axis=1)
        column, height = collider.floor_layers(columns_xz, float(bounds[1, 1]) + 1.0)
        points = np.stack([columns_xz[column, 0], height, columns_xz[column, 1]], axis=1)
        free = np.concatenate([collider.fits(points[i:i + CLEARANCE_BATCH])
                               for i in range(0, len(points), CLEARANCE_BATCH)] or [np.zeros(0, bool)])
        cells, columns = points[free], column[free]
        layers = _column_layers(columns, shape[0] * shape[1])
        return cls(collider.body, low, shape, cells, layers, _link(cells, layers, shape, collider.body.max_climb_m))

    # ------------------------------------------------------------------ queries

    def snap(self, points) -> np.ndarray:
        """(N, 3) the free cell nearest each of ``points`` (N, 3) (nan where the grid has no cell), as
        habitat-sim's ``PathFinder.snap_point`` gives the nearest navmesh point."""
        return self._nearest_cells(points)[1]

    def floor_heights(self, points) -> np.ndarray:
        """(N,) the height of the highest free cell at or below each point (N, 3) (within ``max_climb_m``
        above it, for a point a little under a tread) in its column, nan where there is none."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        heights = self._layer_heights(self._column_of(points))
        below = heights <= points[:, 1:2] + self.body.max_climb_m + TOLERANCE
        heights = np.where(below, heights, -np.inf)
        best = heights.max(axis=1) if heights.shape[1] else np.full(len(points), -np.inf)
        return np.where(np.isfinite(best), best, np.nan)

    def geodesic_distance(self, start, goal) -> float:
        """Metres along the shortest walkable path from ``start`` (3,) to ``goal`` (3,), both snapped to the
        grid; math.inf when no path joins them."""
        path = self.path(start, goal)
        return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) else math.inf

    def path(self, start, goal) -> np.ndarray:
        """(N, 3) the shortest walkable path from ``start`` to ``goal`` (both snapped to the grid) pulled
        taut; (0, 3) when no path joins them."""
        (start_cell,), _ = self._nearest_cells(start)
        (goal_cell,), _ = self._nearest_cells(goal)
        if start_cell < 0 or goal_cell < 0:
            return np.zeros((0, 3))
        distance, predecessors = self._tree(goal_cell)
        if not np.isfinite(distance[start_cell]):
            return np.zeros((0, 3))
        route = [start_cell]
        while route[-1] != goal_cell:
            route.append(int(predecessors[route[-1]]))
        return self._pulled_taut(self.cells[route])

    def grid_distances(self, goal) -> np.ndarray:
        """(C,) metres over the cell graph from every cell to the cell nearest ``goal`` (3,) (inf where
        unreachable): one Dijkstra, kept for the next call with the same goal cell."""
        (goal_cell,), _ = self._nearest_cells(goal)
        return self._tree(goal_cell)[0]

    def cells_near(self, position, radius_m: float) -> np.ndarray:
        """Indices of the free cells within ``radius_m`` of ``position`` (3,) horizontally and within
        ``max_climb_m`` of its height (the agent's own level)."""
        position = np.asarray(position, dtype=np.float64)
        reach = int(math.ceil(radius_m / CELL_M))
        centre = np.round((position[[0, 2]] - self.origin) / CELL_M).astype(np.int64)
        ix, iz = np.meshgrid(*(np.arange(c - reach, c + reach + 1) for c in centre), indexing="ij")
        inside = (ix >= 0) & (ix < self.shape[0]) & (iz >= 0) & (iz < self.shape[1])
        cells = self.layers[(ix[inside] * self.shape[1] + iz[inside])].ravel()
        cells = cells[cells >= 0]
        offset = self.cells[cells] - position
        keep = ((np.hypot(offset[:, 0], offset[:, 2]) <= radius_m + TOLERANCE)
                & (np.abs(offset[:, 1]) <= self.body.max_climb_m + TOLERANCE))
        return cells[keep]

    def route(self, start_cells, targets) -> np.ndarray | None:
        """(R, 3) the cells of the shortest route from any of ``start_cells`` to the cell nearest whichever
        of ``targets`` (T, 3) is closest over the graph, from a start cell on; None when no target is
        reachable (or there is no start cell)."""
        start_cells = np.asarray(start_cells, dtype=np.int64)
        if start_cells.size == 0:
            return None
        distance, predecessors, _ = dijkstra(self.graph, directed=False, indices=start_cells, min_only=True,
                                             return_predecessors=True)
        ends = self._nearest_cells(targets)[0]
        ends = ends[(ends >= 0) & np.isfinite(distance[np.maximum(ends, 0)])]
        if ends.size == 0:
            return None
        route = [int(ends[np.argmin(distance[ends])])]
        while predecessors[route[-1]] >= 0:
            route.append(int(predecessors[route[-1]]))
        return self.cells[route[::-1]]

    def connected(self, a, b) -> np.ndarray:
        """(N,) bool: a walkable path joins each point of ``a`` (N, 3) to the one of ``b`` (N, 3) (both
        snapped to the grid)."""
        if self._components is None:
            self._components = connected_components(self.graph, directed=False)[1]
        cells_a, cells_b = self._nearest_cells(a)[0], self._nearest_cells(b)[0]
        return (cells_a >= 0) & (cells_b >= 0) & (self._components[cells_a] == self._components[cells_b])

    def walkable(self, starts, ends) -> np.ndarray:
        """(N,) bool: the straight line from each of ``starts`` (N, 3) to the one of ``ends`` (N, 3), both on
        the floor, stays on free cells (within ``max_climb_m`` of the line's height) with no climb over
        ``max_climb_m`` between samples LINE_SAMPLE_M apart."""
        starts, ends = (x.reshape(-1, 3) for x in np.broadcast_arrays(np.asarray(starts, np.float64),
                                                                       np.asarray(ends, np.float64)))
        counts = np.maximum(np.ceil(np.hypot(*(ends - starts)[:, [0, 2]].T) / LINE_SAMPLE_M), 1).astype(np.int64)
        line = np.repeat(np.arange(len(starts)), counts + 1)
        first = np.cumsum(counts + 1) - (counts + 1)
        fraction = (np.arange(line.size) - first[line]) / counts[line]
        samples = starts[line] + fraction[:, None] * (ends - starts)[line]
        heights = self._layer_heights(self._column_of(samples))
        off = np.abs(heights - samples[:, 1:2])
        off = np.where(np.isnan(off), np.inf, off)
        if off.shape[1] == 0:
            return np.zeros(len(starts), bool)
        pick = off.argmin(axis=1)
        rows = np.arange(len(samples))
        ok = off[rows, pick] <= self.body.max_climb_m + TOLERANCE
        floor = heights[rows, pick]
        step_ok = np.abs(np.diff(floor)) <= self.body.max_climb_m + TOLERANCE
        ok[1:] &= step_ok | (line[1:] != line[:-1])  # nan floors (no cell) are already not ok
        return np.logical_and.reduceat(ok, first)

    # ------------------------------------------------------------------ internals

    def _nearest_cells(self, points) -> tuple[np.ndarray, np.ndarray]:
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(self.cells) == 0:
            return np.full(len(points), -1), np.full(points.shape, np.nan)
        if self._kdtree is None:
            self._kdtree = cKDTree(self.cells)
        index = self._kdtree.query(points)[1].astype(np.int64)
        return index, self.cells[index]

    def _column_of(self, points: np.ndarray) -> np.ndarray:
        """(N,) flat column index of each point (N, 3), -1 outside the grid."""
        cell = np.round((points[:, [0, 2]] - self.origin) / CELL_M).astype(np.int64)
        inside = np.all((cell >= 0) & (cell < self.shape), axis=1)
        return np.where(inside, cell[:, 0] * self.shape[1] + cell[:, 1], -1)

    def _layer_heights(self, columns: np.ndarray) -> np.ndarray:
        """(N, L) heights of the free cells of each column (nan past its last, and for column -1)."""
        cells = np.where(columns[:, None] >= 0, self.layers[np.maximum(columns, 0)], -1)
        return np.where(cells >= 0, self.cells[np.maximum(cells, 0), 1], np.nan)

    def _tree(self, goal_cell: int) -> tuple[np.ndarray, np.ndarray]:
        if goal_cell not in self._trees:
            distance, predecessors = dijkstra(self.graph, directed=False, indices=goal_cell,
                                              return_predecessors=True)
            self._trees[goal_cell] = (distance, predecessors)
            while len(self._trees) > GOAL_CACHE:
                del self._trees[next(iter(self._trees))]
        return self._trees[goal_cell]

    def _pulled_taut(self, route: np.ndarray) -> np.ndarray:
        """The corners of ``route`` (R, 3) pulled taut: from each kept point, straight to the farthest later
        point that a walkable line reaches (greedy string pulling); then each corner moves along the route
        to where the lines from the corner before and to the one after are walkable and shortest."""
        kept = [0]
        while kept[-1] < len(route) - 1:
            i = kept[-1]
            ahead = np.arange(i + 2, len(route))
            reach = ahead[self.walkable(route[i], route[ahead])] if ahead.size else ahead
            kept.append(int(reach[-1]) if reach.size else i + 1)
        for m in range(1, len(kept) - 1):
            before, after = route[kept[m - 1]], route[kept[m + 1]]
            between = np.arange(kept[m - 1] + 1, kept[m + 1])
            ok = self.walkable(before, route[between]) & self.walkable(route[between], after)
            length = (np.linalg.norm(route[between] - before, axis=1)
                      + np.linalg.norm(after - route[between], axis=1))
            kept[m] = int(between[ok][np.argmin(length[ok])])  # the corner itself is ok
        return route[kept]


def _column_layers(columns: np.ndarray, size: int) -> np.ndarray:
    """(size, L) the cells of each column in order (``columns`` sorted), -1 past a column's last."""
    counts = np.bincount(columns, minlength=size)
    depth = int(counts.max()) if len(columns) else 0
    first = np.cumsum(counts) - counts
    slot = np.arange(len(columns)) - first[columns]
    layers = np.full((size, depth), -1, dtype=np.int64)
    layers[columns, slot] = np.arange(len(columns))
    return layers


def _link(cells: np.ndarray, layers: np.ndarray, shape: tuple[int, int], max_climb_m: float) -> csr_matrix:
    """(C, C) metres between the cells of 8-connected neighbouring columns whose heights differ by at most
    ``max_climb_m`` (each pair once)."""
    size_x, size_z = shape
    index = np.arange(size_x * size_z).reshape(shape)
    rows, cols = [np.zeros(0, np.int64)], [np.zeros(0, np.int64)]
    for dx, dz in ((1, 0), (0, 1), (1, 1), (1, -1)):
        a = index[:size_x - dx, max(0, -dz):size_z - max(0, dz)].ravel()
        b = a + dx * size_z + dz
        for la in range(layers.shape[1]):
            for lb in range(layers.shape[1]):
                ca, cb = layers[a, la], layers[b, lb]
                both = (ca >= 0) & (cb >= 0)
                ca, cb = ca[both], cb[both]
                climb = np.abs(cells[ca, 1] - cells[cb, 1]) <= max_climb_m + TOLERANCE
                rows.append(ca[climb])
                cols.append(cb[climb])
    rows, cols = np.concatenate(rows), np.concatenate(cols)
    lengths = np.linalg.norm(cells[rows] - cells[cols], axis=1)
    return csr_matrix((lengths, (rows, cols)), shape=(len(cells), len(cells)))


_GRIDS: list[tuple[weakref.ref, dict]] = []
_GRID_CACHE_SIZE = 2
