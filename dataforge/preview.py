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
from .description import DatasetDescription
from .errors import InputError, unusable_path
from .images import decode_image, encode_image
from .inspect_dataset import shard_files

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

def read_rows(dataset_dir, sample_ids, table: str = "steps", columns: list[str] | None = None) -> dict[str, dict]:
    """``{sample_id: row}`` for the given ids: each file's sample_id column is scanned, then only the row
    groups holding a wanted id are read. InputError (field ``sample``) for an id the dataset lacks."""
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
    if missing:
        raise InputError(dataset_dir, "sample", f"no {table} sample {missing[0]!r}; ids are "
                         + ("<split>/<episode_id>/<step>" if table == "steps" else "<split>/<episode_id>"))
    return found


def default_sample_id(dataset_dir) -> str:
    """The id of the middle row of the first episode of the first shard (its middle step, or frame with rows
    at every frame)."""
    checked_dataset(dataset_dir)
    files = shard_files(dataset_dir, "steps")
    if not files:
        raise InputError(dataset_dir, "sample", "the dataset has no step rows")
    with reading_rows(files[0]):
        group = pq.read_table(files[0], columns=["sample_id", "episode_id"]).to_pydict()
    first = [sample_id for sample_id, episode in zip(group["sample_id"], group["episode_id"])
             if episode == group["episode_id"][0]]
    return first[len(first) // 2]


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


def _write_png(image: np.ndarray, out_png) -> Path:
    out_png = Path(out_png)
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
    return _write_png(contact_sheet(step_row(dataset_dir, sample_id), description)[0], out_png)


def panorama_preview(dataset_dir, out_png, sample_id: str | None = None) -> Path:
    """Write one sample's panorama, RGB above depth, to the PNG ``out_png`` (default sample as ``preview``)."""
    description = checked_dataset(dataset_dir)[0]
    if not description.panorama.enabled:
        raise InputError(dataset_dir, "panorama.enabled", "the dataset was built without panoramas")
    sample_id = sample_id or default_sample_id(dataset_dir)
    row = read_rows(dataset_dir, [sample_id], columns=["sample_id", "pano_rgb", "pano_depth"])[sample_id]
    return _write_png(panorama_sheet(row, description)[0], out_png)
