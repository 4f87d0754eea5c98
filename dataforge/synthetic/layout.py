"""Floor plan of the procedural demo house, on the floor plane (Habitat x, z in metres; the floor is y = 0).

Rooms are cells of a 2 x 3 grid (4-6 of them, each side 4-6 m) joined by 1 m doorways in the shared walls;
furniture stands against the walls and keeps clear of the room centre and of the corridors from the centre to
each doorway, so routes room centre -> doorway -> next room centre stay free.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

GRID_ROWS, GRID_COLS = 2, 3
ROOM_SIZE_RANGE = (4.0, 6.0)
WALL_HEIGHT_RANGE = (2.6, 3.0)
HALF_WALL = 0.075          # each room owns this much of a wall; shared walls are twice as thick
DOOR_WIDTH = 1.0
DOOR_HEIGHT = 2.1
DOOR_CORNER_MARGIN = 0.9   # doorway edge to the corner of the room
DOOR_APPROACH = 0.8        # route waypoints this far in front of and behind a doorway
CENTRE_KEEP_FREE = 0.8     # half size of the square at each room centre that furniture leaves free
DOOR_KEEP_FREE = (DOOR_WIDTH + 0.6, 1.3)   # width along the wall and depth into the room left free
CORRIDOR_KEEP_FREE = 0.6   # furniture distance from the centre-to-doorway corridors
FURNITURE_GAP = 0.15       # between two pieces of furniture
GOAL_OFFSET = 0.6          # a goal stands this far in front of its landmark

ROOM_TYPES = ("living room", "kitchen", "bedroom", "bathroom", "office", "dining room")
WALL_COLOURS = ((235, 225, 200), (190, 210, 230), (200, 220, 190), (235, 200, 200), (225, 205, 170),
                (215, 200, 230), (210, 210, 210))
FLOOR_COLOURS = ((170, 120, 70), (110, 75, 45), (205, 170, 120), (110, 115, 125), (190, 110, 80),
                 (225, 225, 220))
FURNITURE_COLOURS = {
    "red": (200, 40, 40), "green": (40, 150, 60), "blue": (40, 80, 200), "yellow": (230, 200, 40),
    "orange": (240, 130, 30), "purple": (130, 60, 170), "pink": (240, 130, 170), "white": (235, 235, 235),
    "black": (35, 35, 35), "brown": (120, 80, 40), "grey": (130, 130, 130), "teal": (30, 150, 150),
}


@dataclass(frozen=True)
class FurnitureKind:
    """A kind of furniture: ``width`` along the wall, ``depth`` into the room, ``height``, metres.

    ``vertex_coloured`` kinds are painted per vertex and named without a colour ("plant").
    """

    name: str
    width: float
    depth: float
    height: float
    vertex_coloured: bool = False


KINDS = {kind.name: kind for kind in (
    FurnitureKind("sofa", 2.0, 0.9, 0.85), FurnitureKind("armchair", 0.9, 0.85, 0.9),
    FurnitureKind("tv stand", 1.6, 0.45, 0.55), FurnitureKind("bookshelf", 1.0, 0.35, 1.8),
    FurnitureKind("table", 1.2, 0.8, 0.75), FurnitureKind("counter", 2.0, 0.6, 0.9),
    FurnitureKind("fridge", 0.75, 0.7, 1.8), FurnitureKind("stove", 0.75, 0.65, 0.9),
    FurnitureKind("bed", 2.0, 1.2, 0.9), FurnitureKind("wardrobe", 1.2, 0.6, 2.0),
    FurnitureKind("nightstand", 0.5, 0.45, 0.55), FurnitureKind("desk", 1.2, 0.6, 0.75),
    FurnitureKind("bathtub", 1.7, 0.75, 0.55), FurnitureKind("sink", 0.6, 0.45, 0.85),
    FurnitureKind("cabinet", 0.8, 0.45, 0.9), FurnitureKind("sideboard", 1.6, 0.5, 0.85),
    FurnitureKind("plant", 0.6, 0.6, 1.1, vertex_coloured=True),
    FurnitureKind("lamp", 0.45, 0.45, 1.6, vertex_coloured=True),
)}
ROOM_FURNITURE = {
    "living room": ("sofa", "armchair", "tv stand", "bookshelf", "plant", "lamp"),
    "kitchen": ("counter", "fridge", "stove", "table", "plant"),
    "bedroom": ("bed", "wardrobe", "nightstand", "desk", "lamp"),
    "bathroom": ("bathtub", "sink", "cabinet", "plant"),
    "office": ("desk", "bookshelf", "armchair", "lamp", "plant"),
    "dining room": ("table", "sideboard", "cabinet", "plant", "lamp"),
}


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle on the floor: x in [x0, x1], z in [z0, z1], metres."""

    x0: float
    z0: float
    x1: float
    z1: float

    @classmethod
    def spanning(cls, lo, hi) -> Rect:
        """The rectangle with corners ``lo`` (2,) and ``hi`` (2,) as (x, z)."""
        return cls(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))

    @property
    def lo(self) -> np.ndarray:
        return np.array([self.x0, self.z0])

    @property
    def hi(self) -> np.ndarray:
        return np.array([self.x1, self.z1])

    @property
    def centre(self) -> np.ndarray:
        return (self.lo + self.hi) / 2.0

    def inflated(self, margin: float) -> Rect:
        return Rect.spanning(self.lo - margin, self.hi + margin)

    def overlaps(self, other: Rect) -> bool:
        return bool(np.all(self.lo < other.hi) and np.all(other.lo < self.hi))

    def contains(self, other: Rect) -> bool:
        return bool(np.all(self.lo <= other.lo) and np.all(other.hi <= self.hi))

    def as_array(self) -> np.ndarray:
        """(4,) [x0, z0, x1, z1]."""
        return np.array([self.x0, self.z0, self.x1, self.z1])


def rect_distances(points: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(N, K) distance in metres from points (N, 2) (x, z) to rectangles (K, 4) [x0, z0, x1, z1]; 0 inside."""
    points = np.asarray(points, dtype=np.float64)[:, None, :]
    below = rects[None, :, :2] - points
    above = points - rects[None, :, 2:]
    return np.linalg.norm(np.maximum(np.maximum(below, above), 0.0), axis=-1)


def segment_points(start, end, spacing: float = 0.05) -> np.ndarray:
    """(M, 2) points from ``start`` to ``end`` (both included) at most ``spacing`` metres apart."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    count = max(int(np.ceil(np.linalg.norm(end - start) / spacing)), 1) + 1
    return start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)


@dataclass(frozen=True)
class Room:
    """A grid cell: ``cell`` is bounded by the wall centre lines; ``name`` is its type ("kitchen")."""

    index: int
    name: str
    cell: Rect
    wall_texture: tuple[str, tuple[int, int, int]]    # (pattern in textures.PATTERNS, base colour)
    floor_texture: tuple[str, tuple[int, int, int]]

    @property
    def centre(self) -> np.ndarray:
        return self.cell.centre

    @property
    def interior(self) -> Rect:
        return self.cell.inflated(-HALF_WALL)


@dataclass(frozen=True)
class Door:
    """A doorway between ``rooms`` (a, b) at ``centre`` (2,) in their shared wall; ``normal`` (2,) points
    from a to b."""

    rooms: tuple[int, int]
    centre: np.ndarray
    normal: np.ndarray

    def crossing(self, from_room: int) -> tuple[np.ndarray, np.ndarray]:
        """The waypoints in front of and behind the doorway, walking out of ``from_room``."""
        direction = self.normal if from_room == self.rooms[0] else -self.normal
        return self.centre - DOOR_APPROACH * direction, self.centre + DOOR_APPROACH * direction

    def other(self, room: int) -> int:
        return self.rooms[1] if room == self.rooms[0] else self.rooms[0]

    def keep_free(self, room: int) -> Rect:
        """The area in front of the doorway inside ``room`` that furniture leaves free."""
        into_room = -self.normal if room == self.rooms[0] else self.normal
        along = np.abs(self.normal[::-1])
        width, depth = DOOR_KEEP_FREE
        corners = (self.centre - along * width / 2, self.centre + along * width / 2 + into_room * depth)
        return Rect.spanning(np.minimum(*corners), np.maximum(*corners))


@dataclass(frozen=True)
class Furniture:
    """A landmark standing on the floor of ``room`` on its ``footprint``, its front ``facing`` (2,) into the
    room (its back is against a wall); the height is its kind's."""

    kind: FurnitureKind
    colour: str
    room: int
    footprint: Rect
    facing: np.ndarray

    @property
    def name(self) -> str:
        """What an instruction calls it: "red table", or just "plant" for vertex-coloured kinds."""
        return self.kind.name if self.kind.vertex_coloured else f"{self.colour} {self.kind.name}"

    @property
    def rgb(self) -> tuple[int, int, int]:
        return FURNITURE_COLOURS[self.colour]

    @property
    def goal(self) -> np.ndarray:
        """(2,) the spot ``GOAL_OFFSET`` in front of it where a route to it ends."""
        half_depth = float(np.abs(self.facing) @ (self.footprint.hi - self.footprint.lo)) / 2.0
        return self.footprint.centre + self.facing * (half_depth + GOAL_OFFSET)


@dataclass(frozen=True)
class House:
    """The floor plan; ``wall_height`` metres. Everything is derived from ``make_house(seed)``."""

    seed: int
    rooms: tuple[Room, ...]
    doors: tuple[Door, ...]
    furniture: tuple[Furniture, ...]
    wall_height: float

    def walls_of(self, room: int) -> tuple[list[Rect], list[Rect]]:
        """Footprints of ``room``'s share of its four walls: full-height strips, and doorway openings (the
        wall only spans DOOR_HEIGHT to the ceiling there)."""
        strips, openings = [], []
        for axis, side in itertools.product((0, 1), (0, 1)):
            side_strips, side_openings = _wall_side(self.rooms[room], axis, side, self.doors_of(room))
            strips += side_strips
            openings += side_openings
        return strips, openings

    def wall_strips(self) -> list[Rect]:
        """Footprints of every full-height wall piece in the house."""
        return [strip for room in self.rooms for strip in self.walls_of(room.index)[0]]

    def doors_of(self, room: int) -> list[Door]:
        return [door for door in self.doors if room in door.rooms]

    def obstacles(self) -> np.ndarray:
        """(K, 4) rectangles [x0, z0, x1, z1] an agent must keep clear of: walls and furniture."""
        rects = self.wall_strips() + [item.footprint for item in self.furniture]
        return np.array([r.as_array() for r in rects])

    def clearance(self, points) -> np.ndarray:
        """(N,) distance in metres from each floor point (N, 2) (x, z) to the nearest wall or furniture."""
        return rect_distances(np.reshape(points, (-1, 2)), self.obstacles()).min(axis=1)

    def room_of(self, point) -> int:
        """Index of the room whose cell contains the floor point (2,), -1 outside the house."""
        for room in self.rooms:
            if np.all(room.cell.lo <= point) and np.all(point <= room.cell.hi):
                return room.index
        return -1


def make_house(seed: int) -> House:
    """The deterministic floor plan for ``seed``: rooms, doorways, furniture and the wall height."""
    rng = np.random.default_rng(seed)
    cells = _grid_cells(rng)
    names = rng.permutation(ROOM_TYPES)[: len(cells)]
    wall_looks = _distinct_looks(rng, ("plaster", "stripes"), WALL_COLOURS, len(cells))
    floor_looks = _distinct_looks(rng, ("planks", "tiles"), FLOOR_COLOURS, len(cells))
    rooms = tuple(Room(i, str(names[i]), cells[i], wall_looks[i], floor_looks[i]) for i in range(len(cells)))
    doors = tuple(_place_door(rng, rooms[a], rooms[b]) for a, b in _door_pairs(rng, rooms))
    wall_height = round(float(rng.uniform(*WALL_HEIGHT_RANGE)), 2)
    furniture = _furnish(rng, rooms, doors)
    return House(seed, rooms, doors, furniture, wall_height)


def _grid_cells(rng) -> list[Rect]:
    """Cells of the 2 x 3 grid with random column widths and row depths, 0-2 corner cells left out."""
    widths = np.round(rng.uniform(*ROOM_SIZE_RANGE, GRID_COLS), 1)
    depths = np.round(rng.uniform(*ROOM_SIZE_RANGE, GRID_ROWS), 1)
    xs = np.concatenate([[0.0], np.cumsum(widths)]) - widths.sum() / 2
    zs = np.concatenate([[0.0], np.cumsum(depths)]) - depths.sum() / 2
    corners = [(0, 0), (0, GRID_COLS - 1), (GRID_ROWS - 1, 0), (GRID_ROWS - 1, GRID_COLS - 1)]
    dropped = {corners[i] for i in rng.choice(len(corners), size=int(rng.integers(0, 3)), replace=False)}
    return [Rect(xs[c], zs[r], xs[c + 1], zs[r + 1])
            for r, c in itertools.product(range(GRID_ROWS), range(GRID_COLS)) if (r, c) not in dropped]


def _distinct_looks(rng, patterns, colours, count):
    looks = list(itertools.product(patterns, colours))
    return [looks[i] for i in rng.choice(len(looks), size=count, replace=False)]


def _door_pairs(rng, rooms) -> list[tuple[int, int]]:
    """Pairs of rooms to join: a random spanning tree of the grid adjacency, plus one loop half the time."""
    adjacent = [(a.index, b.index) for a, b in itertools.combinations(rooms, 2)
                if _shared_wall(a.cell, b.cell) is not None]
    order = rng.permutation(len(adjacent))
    group = list(range(len(rooms)))

    def root(i):
        while group[i] != i:
            i = group[i]
        return i

    tree, spare = [], []
    for a, b in (adjacent[i] for i in order):
        if root(a) != root(b):
            group[root(a)] = root(b)
            tree.append((a, b))
        else:
            spare.append((a, b))
    if spare and rng.random() < 0.5:
        tree.append(spare[0])
    return sorted(tree)


def _shared_wall(a: Rect, b: Rect) -> int | None:
    """Axis (0: x, 1: z) along which ``b`` is the next cell after ``a``, or None when they share no wall."""
    for axis in (0, 1):
        other = 1 - axis
        if np.allclose([a.hi[axis], a.lo[other], a.hi[other]], [b.lo[axis], b.lo[other], b.hi[other]]):
            return axis
    return None


def _place_door(rng, a: Room, b: Room) -> Door:
    axis = _shared_wall(a.cell, b.cell)
    other = 1 - axis
    lo, hi = a.cell.lo[other], a.cell.hi[other]
    margin = DOOR_CORNER_MARGIN + DOOR_WIDTH / 2
    centre = np.empty(2)
    centre[axis] = a.cell.hi[axis]
    centre[other] = round(float(rng.uniform(lo + margin, hi - margin)), 2)
    return Door((a.index, b.index), centre, np.eye(2)[axis])


def _wall_side(room: Room, axis: int, side: int, doors: list[Door]) -> tuple[list[Rect], list[Rect]]:
    """Footprints of ``room``'s share of its wall perpendicular to ``axis`` at its low (side 0) or high
    (side 1) end: the full-height strips, and the doorway openings between them."""
    cell, other = room.cell, 1 - axis
    wall = (cell.lo if side == 0 else cell.hi)[axis]
    across = (wall, wall + HALF_WALL) if side == 0 else (wall - HALF_WALL, wall)
    gaps = sorted(float(d.centre[other]) for d in doors
                  if d.normal[axis] and np.isclose(d.centre[axis], wall))
    cuts = [x for gap in gaps for x in (gap - DOOR_WIDTH / 2, gap + DOOR_WIDTH / 2)]
    edges = [cell.lo[other], *cuts, cell.hi[other]]
    pieces = [axis_rect(axis, across, (start, end)) for start, end in zip(edges[:-1], edges[1:])]
    return pieces[::2], pieces[1::2]


def axis_rect(axis: int, span: tuple[float, float], other_span: tuple[float, float]) -> Rect:
    """The rectangle covering ``span`` along ``axis`` (0: x, 1: z) and ``other_span`` along the other axis."""
    lo, hi = np.empty(2), np.empty(2)
    (lo[axis], hi[axis]), (lo[1 - axis], hi[1 - axis]) = sorted(span), sorted(other_span)
    return Rect.spanning(lo, hi)


def _furnish(rng, rooms, doors) -> tuple[Furniture, ...]:
    """Furniture against the walls of every room; (colour, kind) is unique in the house so names are too."""
    used_names: set[str] = set()
    placed: list[Furniture] = []
    for room in rooms:
        room_doors = [d for d in doors if room.index in d.rooms]
        keep_free = [_centre_square(room)] + [d.keep_free(room.index) for d in room_doors]
        corridors = np.concatenate([segment_points(room.centre, d.crossing(room.index)[0]) for d in room_doors])
        in_room: list[Furniture] = []
        for kind_name in ROOM_FURNITURE[room.name]:
            colour = _free_colour(rng, KINDS[kind_name], used_names)
            item = _fit_against_wall(rng, room, KINDS[kind_name], colour, keep_free, corridors, in_room)
            if item is not None:
                in_room.append(item)
                used_names.add(item.name)
        placed += in_room
    return tuple(placed)


def _centre_square(room: Room) -> Rect:
    return Rect.spanning(room.centre - CENTRE_KEEP_FREE, room.centre + CENTRE_KEEP_FREE)


def _free_colour(rng, kind: FurnitureKind, used_names: set[str]) -> str:
    free = [c for c in FURNITURE_COLOURS if f"{c} {kind.name}" not in used_names]
    return str(free[rng.integers(len(free))])


def _fit_against_wall(rng, room, kind, colour, keep_free, corridors, others, tries: int = 40):
    """A piece of furniture with its back to a random wall of ``room`` that stays inside the room, clear of
    the ``keep_free`` rectangles, ``corridors`` points and ``others``; None when ``tries`` placements fail."""
    interior = room.interior
    for _ in range(tries):
        axis, side = int(rng.integers(2)), int(rng.integers(2))
        facing = np.eye(2)[axis] * (1.0 if side == 0 else -1.0)
        wall = (interior.lo if side == 0 else interior.hi)[axis]
        start = round(float(rng.uniform(interior.lo[1 - axis], interior.hi[1 - axis] - kind.width)), 3)
        footprint = axis_rect(axis, (wall, wall + facing[axis] * kind.depth), (start, start + kind.width))
        if not interior.contains(footprint) or any(footprint.overlaps(r) for r in keep_free):
            continue
        if any(footprint.inflated(FURNITURE_GAP).overlaps(o.footprint) for o in others):
            continue
        if rect_distances(corridors, footprint.as_array()[None]).min() < CORRIDOR_KEEP_FREE:
            continue
        return Furniture(kind, colour, room.index, footprint, facing)
    return None
