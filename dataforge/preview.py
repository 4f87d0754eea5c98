"""Contact sheets: one step sample of a built dataset drawn as one PNG, to see what a model is given.

``contact_sheet(row, description)`` lays the sample out top to bottom, every image at its stored size (no scaling):

    header       sample id, scene, step t of n, position (m) and heading (degrees)
    instruction  the instruction
    history      the history frames oldest first, then the current frame (framed in orange), each W x H
    panorama     step t on the left, step t+1 on the right; in each the RGB images above the depth images:
                 cube faces left, front, right, back (f x f each) or one equirect image
    legend       the depth colour bar from dmin to dmax
    actions      the next K actions, numbered

Text blocks are wrapped to the sheet width, LINE pixels per line; every image row has a CAPTION band above
its images; blocks and images are GAP apart, the two panorama halves SECTION apart, with a MARGIN border:

    width  = 2 MARGIN + max((N + 1) W + N GAP,  2 (F f + (F - 1) GAP) + SECTION,  MIN_TEXT_WIDTH)
    height = 2 MARGIN + (blocks - 1) GAP + LINE (header + instruction + actions lines + 1 legend line)
             + (CAPTION + H) + 2 (CAPTION + f)

for N history frames and F panorama images of width f (an equirect is 2f x f). Without a panorama the
panorama rows and the legend are left out.

Text is drawn with Pillow in an installed font for its script (SCRIPT_FONTS: Latin, and the Devanagari and
Telugu of RxR's Hindi and Telugu instructions; scripts/setup.sh installs them), shaped when Pillow has raqm.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pyarrow.parquet as pq
from PIL import Image, ImageDraw, ImageFont

from .depth import DepthEncoding, palette
from .dataset_check import checked_dataset, reading_rows
from .description import INFO, DatasetDescription
from .errors import InputError, unusable_path
from .images import decode_image, encode_image
from .inspect_dataset import shard_files
from .recipe import is_uri

MARGIN, GAP, SECTION = 12, 6, 24
LINE, CAPTION = 20, 16
MIN_TEXT_WIDTH = 480
TEXT_PX, CAPTION_PX = 14, 11  # font sizes
BACKGROUND, TEXT, MUTED, HIGHLIGHT = (28, 28, 28), (235, 235, 235), (165, 165, 165), (255, 160, 0)

Box = tuple[int, int, int, int]  # x, y, width, height in pixels

log = logging.getLogger(__name__)

# Fonts by script, the first file found under FONT_DIRS is used; the Debian package that ships the first one.
# RxR instructions are in English, Hindi and Telugu, one script each.
SCRIPT_FONTS = {
    "latin": (("DejaVuSans.ttf", "NotoSans-Regular.ttf"), "fonts-dejavu-core"),
    "devanagari": (("Lohit-Devanagari.ttf", "NotoSansDevanagari-Regular.ttf"), "fonts-lohit-deva"),
    "telugu": (("Lohit-Telugu.ttf", "NotoSansTelugu-Regular.ttf"), "fonts-lohit-telu"),
}
SCRIPT_BLOCKS = {"devanagari": (0x0900, 0x097F), "telugu": (0x0C00, 0x0C7F)}  # Unicode code point ranges
FONT_DIRS = ("/usr/share/fonts", "/usr/local/share/fonts", "~/.local/share/fonts", "~/.fonts")


# ---------------------------------------------------------------- finding samples

def read_rows(dataset_dir, sample_ids, table: str = "steps", columns: list[str] | None = None,
              strict: bool = True) -> dict[str, dict]:
    """``{sample_id: row}`` for the given ids: each file's sample_id column is scanned, then only the row
    groups holding a wanted id are read. InputError (field ``sample``) for an id the dataset lacks, unless
    not ``strict`` (then it is left out)."""
    wanted, found = set(sample_ids), {}
    for path in shard_files(dataset_dir, table):
        if len(found) == len(wanted):
            break
        parquet = pq.ParquetFile(path)
        with reading_rows(path):
            ids = parquet.read(columns=["sample_id"]).column(0).to_pylist()
        hits = [i for i, sample_id in enumerate(ids) if sample_id in wanted]
        starts = np.cumsum([0] + [parquet.metadata.row_group(g).num_rows for g in range(parquet.num_row_groups)])
        groups = np.searchsorted(starts, hits, side="right") - 1
        for g in sorted(set(groups.tolist())):
            with reading_rows(path):
                rows = parquet.read_row_group(g, columns=columns).to_pylist()
            for i in np.asarray(hits)[groups == g].tolist():
                found[ids[i]] = rows[i - starts[g]]
    missing = sorted(wanted - set(found))
    if missing and strict:
        raise InputError(dataset_dir, "sample", f"no {table} sample {missing[0]!r}; ids are "
                         + ("<split>/<episode_id>/<step>" if table == "steps" else "<split>/<episode_id>"))
    return found


def default_sample_id(dataset_dir) -> str:
    """The id of the middle row of the first episode of the first shard with rows (its middle step, or frame
    with rows at every frame; a closed-loop build's keep filters may leave a shard, or all, without rows)."""
    checked_dataset(dataset_dir)
    for path in shard_files(dataset_dir, "steps"):
        with reading_rows(path):
            group = pq.read_table(path, columns=["sample_id", "episode_id"]).to_pydict()
        if group["sample_id"]:
            first = [sample_id for sample_id, episode in zip(group["sample_id"], group["episode_id"])
                     if episode == group["episode_id"][0]]
            return first[len(first) // 2]
    raise InputError(dataset_dir, "sample", "the dataset has no step rows")


def step_row(dataset_dir, sample_id: str) -> dict:
    """The step row ``sample_id``; with history stored as references its ``history`` is filled in with the
    referenced steps' ``rgb`` images (or frames', from table frames), so every row looks embedded."""
    row = read_rows(dataset_dir, [sample_id])[sample_id]
    episode = f"{row['split']}/{row['episode_id']}"
    if row.get("history_steps") and not row["history"]:
        ids, table = [f"{episode}/{s}" for s in row["history_steps"]], "steps"
    elif row.get("history_frames") and not row["history"]:
        ids, table = [f"{episode}/f{f}" for f in row["history_frames"]], "frames"
    else:
        return row
    earlier = read_rows(dataset_dir, ids, table, columns=["sample_id", "rgb"])
    row["history"] = [earlier[i]["rgb"] for i in ids]
    return row


def decoded(row: dict, column: str) -> list[np.ndarray]:
    """The decoded images of an image or image-list column of a row: (H, W, 3) uint8 RGB each."""
    value = row.get(column)
    items = [] if value is None else value if isinstance(value, list) else [value]
    return [decode_image(item["bytes"]) for item in items]


# ---------------------------------------------------------------- layout

def text_script(text: str) -> str:
    """The script of ``text`` that needs its own font: "devanagari", "telugu", else "latin"."""
    for script, (low, high) in SCRIPT_BLOCKS.items():
        if any(low <= ord(ch) <= high for ch in text):
            return script
    return "latin"


@lru_cache(maxsize=None)
def font_file(script: str) -> Path | None:
    """The installed font file for ``script`` (see SCRIPT_FONTS), or None."""
    names, _ = SCRIPT_FONTS[script]
    found: dict[str, Path] = {}
    for folder in FONT_DIRS:
        for root, _, files in os.walk(Path(folder).expanduser()):
            found.update({name: Path(root, name) for name in files if name in names and name not in found})
    return next((found[name] for name in names if name in found), None)


@lru_cache(maxsize=None)
def sheet_font(script: str, size: int) -> ImageFont.FreeTypeFont:
    """The font that draws ``script`` (a key of SCRIPT_FONTS) at ``size`` pixels. Without an installed font
    for a non-Latin script: Pillow's own Latin font, with a warning that names the package to install (the
    text then shows as empty boxes)."""
    path = font_file(script)
    if path is not None:
        return ImageFont.truetype(str(path), size)
    if script != "latin":
        log.warning("no %s font found, so preview text in that script shows as boxes; install one "
                    "(Debian/Ubuntu: apt-get install %s)", script.capitalize(), SCRIPT_FONTS[script][1])
    return ImageFont.load_default(size)


def text_width(text: str, size: int = TEXT_PX) -> int:
    """Pixels that ``text`` takes in the sheet font of ``size``."""
    return math.ceil(sheet_font(text_script(text), size).getlength(text))


def wrap_text(text: str, width: int, size: int = TEXT_PX) -> list[str]:
    """``text`` broken at spaces into lines at most ``width`` pixels wide in the sheet font (a word wider than
    that is broken between characters)."""
    def fits(s: str) -> bool:
        return text_width(s, size) <= width

    lines: list[str] = []
    for word in text.split():
        if lines and fits(f"{lines[-1]} {word}"):
            lines[-1] = f"{lines[-1]} {word}"
            continue
        while not fits(word) and len(word) > 1:
            cut = max(k for k in range(1, len(word) + 1) if k == 1 or fits(word[:k]))
            lines.append(word[:cut])
            word = word[cut:]
        lines.append(word)
    return lines or [""]


@dataclass
class _Sheet:
    """Collects text and images top to bottom, then draws them: ``add_*`` lay out, ``draw`` paints."""

    width: int
    y: int = MARGIN
    texts: list = field(default_factory=list)      # (x, top, text, size, colour)
    images: dict = field(default_factory=dict)     # name -> (x, y, image)
    frames: list = field(default_factory=list)     # highlighted boxes

    def _next_block(self) -> None:
        if self.texts or self.images:
            self.y += GAP

    def add_text(self, text: str, colour=TEXT) -> None:
        self._next_block()
        for line in wrap_text(text, self.width - 2 * MARGIN):
            self.texts.append((MARGIN, self.y, line, TEXT_PX, colour))
            self.y += LINE

    def add_images(self, items: list[tuple[str, str, np.ndarray, int]]) -> None:
        """One row of ``(name, caption, image, x)``, the captions above the images."""
        self._next_block()
        for name, caption, image, x in items:
            self.texts.append((x, self.y, _fit(caption, image.shape[1]), CAPTION_PX, MUTED))
            self.images[name] = (x, self.y + CAPTION, image)
        self.y += CAPTION + max(image.shape[0] for _, _, image, _ in items)

    def add_legend(self, label: str, bar: np.ndarray, after: str) -> None:
        """One line: ``label``, the colour ``bar`` (narrowed to fit the sheet, at least 32 px), ``after``."""
        self._next_block()
        x = MARGIN + text_width(label) + GAP
        room = self.width - MARGIN - x - GAP - text_width(after)
        if room < bar.shape[1]:
            bar = cv2.resize(bar, (max(room, 32), bar.shape[0]), interpolation=cv2.INTER_NEAREST)
        self.texts.append((MARGIN, self.y, label, TEXT_PX, TEXT))
        self.images["depth_legend"] = (x, self.y + (LINE - bar.shape[0]) // 2, bar)
        self.texts.append((x + bar.shape[1] + GAP, self.y, after, TEXT_PX, TEXT))
        self.y += LINE

    def draw(self) -> tuple[np.ndarray, dict[str, Box]]:
        canvas = np.empty((self.y + MARGIN, self.width, 3), np.uint8)
        canvas[:] = BACKGROUND
        boxes = {}
        for name, (x, y, image) in self.images.items():
            h, w = image.shape[:2]
            canvas[y:y + h, x:x + w] = image
            boxes[name] = (x, y, w, h)
        for name in self.frames:
            x, y, w, h = boxes[name]
            cv2.rectangle(canvas, (x - 3, y - 3), (x + w + 2, y + h + 2), HIGHLIGHT, 2)
        page = Image.fromarray(canvas)
        pen = ImageDraw.Draw(page)
        for x, top, text, size, colour in self.texts:
            pen.text((x, top + 1), text, font=sheet_font(text_script(text), size), fill=colour)
        return np.asarray(page).copy(), boxes


def _fit(text: str, width: int) -> str:
    """``text`` cut to at most ``width`` pixels in the caption font."""
    while text and text_width(text, CAPTION_PX) > width:
        text = text[:-1]
    return text


def _xs(widths: list[int], start: int) -> list[int]:
    """Left edges of images of ``widths`` laid out GAP apart from ``start``."""
    return [start + sum(widths[:i]) + i * GAP for i in range(len(widths))]


def _group_width(images: list[np.ndarray]) -> int:
    return sum(image.shape[1] for image in images) + GAP * (len(images) - 1) if images else 0


# ---------------------------------------------------------------- sheets

def contact_sheet(row: dict, description: DatasetDescription) -> tuple[np.ndarray, dict[str, Box]]:
    """The contact sheet of a step ``row`` (history filled in, see ``step_row``) of the dataset that
    ``description`` describes: (H, W, 3) uint8 RGB and the box of every image on it, by name: "history[i]",
    "rgb", "pano_rgb[j]", "pano_depth[j]", "next_pano_rgb[j]", "next_pano_depth[j]", "depth_legend"."""
    history, now = decoded(row, "history"), decoded(row, "rgb")[0]
    has_pano = description.panorama.enabled
    panos = {f"{prefix}_{kind}": decoded(row, f"{prefix}_{kind}") for prefix in ("pano", "next_pano")
             for kind in ("rgb", "depth")}  # now and next step, each RGB and colour-mapped depth
    half = _group_width(panos["pano_rgb"])
    strip = _group_width(history + [now])
    sheet = _Sheet(2 * MARGIN + max(strip, 2 * half + SECTION if has_pano else 0, MIN_TEXT_WIDTH))

    t, n = row["step"], row["num_steps"]
    position = ", ".join(f"{v:.2f}" for v in row["position"])
    sheet.add_text(f"{row['sample_id']} | scene {row['scene_id']} | step {t} of 0..{n - 1} | "
                   f"position ({position}) m | heading {math.degrees(row['yaw']):.1f} deg")
    sheet.add_text(f"instruction: {row['instruction']}")
    xs = _xs([image.shape[1] for image in history + [now]], MARGIN)
    # a history of merged steps is labelled by step (t=), one of frames (history.source primitive) by frame (f=)
    marks = [f"t={s}" for s in row["history_steps"]] if "history_steps" in row else \
        [f"f={f}" for f in row["history_frames"]]
    sheet.add_images([(f"history[{i}]", mark, image, x)
                      for i, (mark, image, x) in enumerate(zip(marks, history, xs))]
                     + [("rgb", f"now t={t}", now, xs[-1])])
    sheet.frames.append("rgb")
    if has_pano:
        faces = description.panorama.faces
        after = min(t + 1, n - 1)
        for kind in ("rgb", "depth"):
            items = []
            for prefix, step, start in (("pano", t, MARGIN), ("next_pano", after, MARGIN + half + SECTION)):
                images = panos[f"{prefix}_{kind}"]
                for j, (face, image, x) in enumerate(zip(faces, images, _xs([i.shape[1] for i in images], start))):
                    caption = f"{kind} t={step} {face}" if j == 0 else face
                    items.append((f"{prefix}_{kind}[{j}]", caption, image, x))
            sheet.add_images(items)
        sheet.add_legend(*_legend(description.depth_encoding))
    actions = [f"{i + 1}. {a['text']}" for i, a in enumerate(row["actions"])]
    sheet.add_text("next actions: " + (" | ".join(actions) or "none"))
    return sheet.draw()


def _legend(encoding: DepthEncoding) -> tuple[str, np.ndarray, str]:
    """(label, colour bar (8, L, 3) uint8 from dmin at the left to dmax, text after it)."""
    bar = np.repeat(palette(encoding.colormap)[None], 8, axis=0)
    return (f"depth ({encoding.mode}, {encoding.colormap}): {encoding.dmin:g} m", bar,
            f"{encoding.dmax:g} m    black = no hit")


def panorama_sheet(row: dict, description: DatasetDescription) -> tuple[np.ndarray, dict[str, Box]]:
    """A step row's RGB panorama images above its depth images, under a one-line title:
    (H, W, 3) uint8 RGB and the boxes "pano_rgb[j]", "pano_depth[j]"."""
    rgb, depth = decoded(row, "pano_rgb"), decoded(row, "pano_depth")
    if not rgb:
        raise ValueError(f"sample {row['sample_id']} has no panorama")
    faces = description.panorama.faces
    sheet = _Sheet(2 * MARGIN + _group_width(rgb))
    sheet.add_text(row["sample_id"])
    xs = _xs([image.shape[1] for image in rgb], MARGIN)
    for column, images in (("pano_rgb", rgb), ("pano_depth", depth)):
        sheet.add_images([(f"{column}[{j}]", face, image, x)
                          for j, (face, image, x) in enumerate(zip(faces, images, xs))])
    return sheet.draw()


def _write_png(image: np.ndarray, out_png, dataset_dir) -> Path:
    """Write ``image`` to ``out_png``, never into the dataset folder it shows (where it could replace a shard)."""
    out_png = Path(out_png)
    if not is_uri(str(dataset_dir)) and out_png.resolve().is_relative_to(Path(dataset_dir).resolve()):
        raise InputError(out_png, "--output", f"is inside the dataset folder {dataset_dir}; write the PNG outside it")
    with unusable_path(out_png, "--output", "write the PNG"):
        out_png.parent.mkdir(parents=True, exist_ok=True)
        out_png.write_bytes(encode_image(image, "png"))
    return out_png


def preview(dataset_dir, out_png, sample_id: str | None = None) -> Path:
    """Write the contact sheet of step sample ``sample_id`` (default: the middle step of the first episode)
    of the dataset in ``dataset_dir`` (checked against its manifest first) to the PNG ``out_png``; returns its
    path."""
    description = checked_dataset(dataset_dir)[0]
    sample_id = sample_id or default_sample_id(dataset_dir)
    return _write_png(contact_sheet(step_row(dataset_dir, sample_id), description)[0], out_png, dataset_dir)


def panorama_preview(dataset_dir, out_png, sample_id: str | None = None) -> Path:
    """Write one sample's panorama, RGB above depth, to the PNG ``out_png`` (default sample as ``preview``)."""
    description = checked_dataset(dataset_dir)[0]
    if not description.panorama.enabled:
        raise InputError(dataset_dir, "panorama.enabled", "the dataset was built without panoramas")
    sample_id = sample_id or default_sample_id(dataset_dir)
    row = read_rows(dataset_dir, [sample_id], columns=["sample_id", "pano_rgb", "pano_depth"])[sample_id]
    return _write_png(panorama_sheet(row, description)[0], out_png, dataset_dir)


# ---------------------------------------------------------------- top-down maps

MAP_PX_PER_M = 40          # map scale; a larger scene is drawn smaller, to at most MAP_MAX_PX a side
MAP_MAX_PX = 1200
MAP_MARGIN_M = 1.0         # floor shown around the paths and the goal
FLOOR_BAND_M = 0.5         # reachable floor cells this far above or below the path's heights are drawn
WALKABLE, REFERENCE, EXPERT, POLICY, TAKEOVER, GOAL, START = ((92, 92, 92), (80, 160, 255), (80, 220, 120),
                                                              (255, 160, 0), (235, 50, 50), (235, 50, 50),
                                                              (245, 245, 245))


@dataclass(frozen=True)
class TopDown:
    """What a map shows of one episode: ``path`` (N, 3) the positions taken (the start, then after each
    action), ``expert_acted`` (N - 1,) who took each action (None for a plain episode: its own path),
    ``reference`` (M, 3), ``goal`` (3,), ``takeovers`` the action indices where the expert took over, and a
    caption line."""

    scene_id: str
    path: np.ndarray
    reference: np.ndarray
    goal: np.ndarray
    expert_acted: tuple[bool, ...] | None
    takeovers: tuple[int, ...]
    caption: str


def episode_top_down(dataset_dir, episode: str) -> TopDown:
    """The ``TopDown`` of ``episode`` ("<split>/<episode_id>"): a closed-loop rollout from table rollouts
    (the path taken, who drove, the reference, where the expert took over), any other episode from its rows
    (table frames where the build has it, else its step rows: the path is its own reference). The dataset
    is checked against its manifest first."""
    description = checked_dataset(dataset_dir)[0]
    if "rollouts" in description.tables:
        rows = read_rows(dataset_dir, [episode], "rollouts", strict=False)
        if episode in rows:
            row = rows[episode]
            caption = (f"{episode} | {row['policy']} round {row['round']} | success {row['success']} | "
                       f"spl {row['spl']:.2f} | ndtw {row['ndtw']:.2f} | {row['distance_to_goal']:.2f} m to the goal "
                       f"| {row['interventions']} takeovers")
            return TopDown(row["scene_id"], np.reshape(row["path"], (-1, 3)), np.reshape(row["reference"], (-1, 3)),
                           np.asarray(row["goal"]), tuple(row["expert_acted"]), tuple(row["intervention_steps"]),
                           caption)
    table, order = ("frames", "frame_index") if "frames" in description.tables else ("steps", "step")
    split, _, episode_id = episode.partition("/")
    rows = []
    for path in shard_files(dataset_dir, table):
        with reading_rows(path):
            found = pq.read_table(path, columns=["split", "episode_id", "scene_id", order, "position"],
                                  filters=[("episode_id", "==", episode_id), ("split", "==", split)]).to_pylist()
        rows += found
    if not rows:
        raise InputError(dataset_dir, "map", f"no episode {episode!r} in the dataset (give <split>/<episode_id>)")
    rows.sort(key=lambda r: r[order])
    positions = np.array([r["position"] for r in rows], dtype=np.float64)
    return TopDown(rows[0]["scene_id"], positions, positions, positions[-1], None, (),
                   f"{episode} | its own path ({table} rows)")


def floor_cells(description: DatasetDescription, view: TopDown) -> np.ndarray:
    """(C, 3) the floor cells that the start of ``view`` can walk to (``recovery.navigation.NavGrid`` of the
    dataset's scene for the recipe's body: every level, stairs included), within FLOOR_BAND_M of the heights
    its path passes: the floor plan from the mesh (a table top, a floor above or below is not on it)."""
    from .inputs import resolve_inputs
    from .recipe import recipe_from_dict
    from .recovery.navigation import NavGrid
    from .scenes import get_scene, resolve_scene_path

    recipe = recipe_from_dict(description.recipe, ".", source=f"{INFO} recipe")
    scene = get_scene(resolve_scene_path(resolve_inputs(recipe).scenes_root, view.scene_id), recipe.inputs.up_axis)
    grid = NavGrid.for_scene(scene, recipe.dagger.agent)
    cells = grid.cells
    reachable = grid.connected(cells, np.broadcast_to(view.path[0], cells.shape))
    heights = view.path[:, 1]
    return cells[reachable & (cells[:, 1] >= heights.min() - FLOOR_BAND_M) & (cells[:, 1] <= heights.max()
                                                                              + FLOOR_BAND_M)]


def top_down_map(view: TopDown, cells: np.ndarray) -> tuple[np.ndarray, "MapFrame"]:
    """The map image (H, W, 3) of ``view`` over the floor ``cells`` (``floor_cells``), and its frame (metres to
    pixels): walkable floor grey, the reference path blue, the path taken green where the expert acted and
    orange where the policy did (a plain episode's path is its reference), the takeovers as red rings, the
    start white, the goal a red dot inside a ring of 3 m (VLN-CE's success distance)."""
    from .dagger import SUCCESS_DISTANCE_M
    from .recovery.navigation import CELL_M

    points = np.vstack([view.path, view.reference, view.goal[None]])
    frame = MapFrame.around(points[:, [0, 2]])
    canvas = np.empty((frame.height, frame.width, 3), np.uint8)
    canvas[:] = BACKGROUND
    cell_px = max(1, math.ceil(CELL_M * frame.scale))
    for x, y in frame.pixels(cells):
        canvas[max(y, 0):y + cell_px, max(x, 0):x + cell_px] = WALKABLE
    cv2.polylines(canvas, [frame.pixels(view.reference)], False, REFERENCE, 2, cv2.LINE_AA)
    path = frame.pixels(view.path)
    for i in range(len(path) - 1):
        colour = REFERENCE if view.expert_acted is None else EXPERT if view.expert_acted[i] else POLICY
        cv2.line(canvas, tuple(map(int, path[i])), tuple(map(int, path[i + 1])), colour, 2, cv2.LINE_AA)
    for step in view.takeovers:
        cv2.circle(canvas, tuple(map(int, path[step])), 6, TAKEOVER, 2, cv2.LINE_AA)
    goal = tuple(map(int, frame.pixels(view.goal[None])[0]))
    cv2.circle(canvas, goal, max(2, int(round(SUCCESS_DISTANCE_M * frame.scale))), GOAL, 1, cv2.LINE_AA)
    cv2.circle(canvas, goal, 5, GOAL, -1, cv2.LINE_AA)
    cv2.circle(canvas, tuple(map(int, path[0])), 5, START, -1, cv2.LINE_AA)
    return canvas, frame


@dataclass(frozen=True)
class MapFrame:
    """Metres (x, z) to map pixels: ``scale`` px per metre, the (x, z) of pixel (0, 0); north (-Z, the way
    a zero yaw faces) is up."""

    origin: tuple[float, float]
    scale: float
    width: int
    height: int

    @classmethod
    def around(cls, xz: np.ndarray) -> "MapFrame":
        low, high = xz.min(axis=0) - MAP_MARGIN_M, xz.max(axis=0) + MAP_MARGIN_M
        scale = min(MAP_PX_PER_M, MAP_MAX_PX / float(max(high - low)))
        width, height = (int(math.ceil(float(v) * scale)) + 1 for v in high - low)
        return cls((float(low[0]), float(low[1])), scale, width, height)

    def pixels(self, points) -> np.ndarray:
        """(N, 2) int32 pixel (column, row) of each point (N, 3)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        return np.round((points[:, [0, 2]] - self.origin) * self.scale).astype(np.int32)


def map_sheet(view: TopDown, cells: np.ndarray) -> tuple[np.ndarray, dict[str, Box]]:
    """The map of ``view`` with its caption above and the legend below."""
    image, frame = top_down_map(view, cells)
    sheet = _Sheet(width=max(image.shape[1] + 2 * MARGIN, MIN_TEXT_WIDTH))
    sheet.add_text(view.caption)
    sheet.add_images([("map", f"scene {view.scene_id}", image, MARGIN)])
    sheet.add_text(f"grey: the floor walkable from the start (from the mesh), north (-Z) up, {frame.scale:.0f} px "
                   "a metre; white: start; red: goal (ring: 3 m); blue: reference path; path taken: green where "
                   "the expert acted, orange where the policy did; red rings: the expert took over", MUTED)
    return sheet.draw()


def map_preview(dataset_dir, out_png, episode: str) -> Path:
    """Write the top-down map of ``episode`` ("<split>/<episode_id>") of the dataset in ``dataset_dir`` to the
    PNG ``out_png``; returns its path."""
    view = episode_top_down(dataset_dir, episode)
    sheet = map_sheet(view, floor_cells(DatasetDescription.read(dataset_dir), view))[0]
    return _write_png(sheet, out_png, dataset_dir)
