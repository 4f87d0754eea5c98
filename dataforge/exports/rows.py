"""A build's rows as an exporter reads them: one Parquet row group at a time (never a whole shard's images),
only the columns asked for, grouped into episodes.

    for episode in episodes(dataset_dir, description, "steps", ["rgb", "actions"], "step", bar):
        episode.rows        # the episode's rows in order: step (or frame_index) 0, 1, ...
        episode.key         # (split, episode_id)
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Sequence

import pyarrow.parquet as pq
from tqdm import tqdm

from ..dataset_check import reading_rows
from ..description import INFO, DatasetDescription
from ..errors import InputError
from ..geometry import quaternion_to_yaw

ID_COLUMNS = ("split", "scene_id", "episode_id", "trajectory_id", "instruction")
_SUFFIXES = ((b"\xff\xd8\xff", ".jpg"), (b"\x89PNG\r\n\x1a\n", ".png"))


@dataclass(frozen=True)
class Episode:
    """The rows of one episode of a table, in order of ``order_column``; ``file`` is the Parquet file."""

    file: Path
    rows: list[dict]

    @property
    def key(self) -> tuple[str, str]:
        return self.rows[0]["split"], self.rows[0]["episode_id"]

    @property
    def name(self) -> str:
        """``<split>/<episode_id>``, as sample ids start."""
        return "/".join(self.key)


def table_files(dataset_dir: Path, description: DatasetDescription, table: str) -> list[Path]:
    """The Parquet files of ``table``: split by split in a build of several splits (so each split's episodes
    come together), else in name order."""
    info = description.tables[table]
    if info.split_files:
        return [Path(dataset_dir) / f for files in info.split_files.values() for f in files]
    return sorted(Path(dataset_dir).glob(info.path))


def require_columns(dataset_dir: Path, description: DatasetDescription, table: str, columns: Sequence[str],
                    fmt: str) -> None:
    """InputError naming meta/info.json when the build lacks ``table`` or one of its ``columns``."""
    source = Path(dataset_dir) / INFO
    if table not in description.tables:
        raise InputError(source, f"tables.{table}", f"missing: dataset {description.name!r} has no {table} "
                                                    f"table, which the {fmt} export reads")
    features = description.tables[table].features
    for column in columns:
        if column not in features:
            raise InputError(source, f"tables.{table}.features.{column}",
                             f"missing: the {fmt} export reads this column")


def step_order(description: DatasetDescription) -> str:
    """The column that numbers a steps row within its episode: ``frame_index`` where there is a row at every
    frame (``step_rows: primitive``; ``step`` then repeats), else ``step``."""
    return "frame_index" if "frame_index" in description.tables["steps"].features else "step"


class JsonLists:
    """One JSON list per split, ``<out_dir>/<split>/<name>``, written a record at a time (an export's records
    never all in memory), one record per line: readable, where indented JSON is 1.5-3x the size (measured on
    the demo's exports). ``counts`` the records per split; ``close`` ends every list."""

    def __init__(self, out_dir: Path, name: str):
        self.out_dir, self.name = out_dir, name
        self.counts: dict[str, int] = {}
        self._files: dict = {}

    def add(self, split: str, record: dict) -> None:
        if split not in self._files:
            (self.out_dir / split).mkdir(parents=True, exist_ok=True)
            self._files[split] = open(self.out_dir / split / self.name, "w", encoding="utf-8")
            self._files[split].write("[")
        separator = "," if self.counts.get(split) else ""
        self._files[split].write(f"{separator}\n{json.dumps(record, ensure_ascii=False)}")
        self.counts[split] = self.counts.get(split, 0) + 1

    def close(self) -> None:
        for f in self._files.values():
            f.write("\n]\n")
            f.close()
        self._files = {}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def summary(self, what: str) -> str:
        """"<n> <what> in <k> split(s) (<names>)"."""
        return f"{sum(self.counts.values())} {what} in {len(self.counts)} split(s) ({', '.join(self.counts)})"


def sample_copies(dataset_dir: Path, description: DatasetDescription) -> Counter | None:
    """How many samples each steps row is in the build's balance index (``recipe.rebalance``; a row it drops
    is 0), or None for a build without one."""
    if description.balance is None:
        return None
    ids = pq.read_table(Path(dataset_dir) / description.balance.file, columns=["sample_id"]).column(0)
    return Counter(ids.to_pylist())


def check_fps(fps) -> None:
    """InputError unless ``fps`` (``--fps``) is an integer >= 1."""
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
        raise InputError("", "--fps", f"must be an integer >= 1, got {fps!r}")


def primitive_taken(episode: Episode, f: int) -> int:
    """The primitive action taken at frame ``f`` of an episode of table frames: the one that led to frame
    f + 1 (its ``action``), the stop (0) at the last frame."""
    return episode.rows[f + 1]["action"] if f + 1 < len(episode.rows) else 0


def frame_yaw(episode: Episode, f: int) -> float:
    """The heading (radians about +Y) of frame ``f``'s ``rotation``; InputError naming the row otherwise."""
    row = episode.rows[f]
    try:
        return quaternion_to_yaw(row["rotation"])
    except ValueError as err:
        raise InputError(episode.file, f"{row['sample_id']}.rotation", str(err)) from None


def count_rows(files: Sequence[Path]) -> int:
    """Rows in ``files``, from their footers."""
    return sum(pq.ParquetFile(f).metadata.num_rows for f in files)


def episodes(dataset_dir: Path, description: DatasetDescription, table: str, columns: Sequence[str],
             order_column: str, bar: tqdm | None = None) -> Iterator[Episode]:
    """Every episode of ``table`` with ``columns`` (and the id columns), reading one row group at a time.

    An episode's rows must be together and numbered 0, 1, ... in ``order_column``: otherwise InputError
    naming the file and the column.
    """
    wanted = list(dict.fromkeys([*ID_COLUMNS, order_column, *columns]))
    seen: set[tuple[str, str]] = set()
    for path in table_files(dataset_dir, description, table):
        parquet = pq.ParquetFile(path)
        rows: list[dict] = []
        for g in range(parquet.num_row_groups):
            with reading_rows(path):
                group = parquet.read_row_group(g, columns=wanted).to_pylist()
            for row in group:
                if rows and (row["split"], row["episode_id"]) != (rows[0]["split"], rows[0]["episode_id"]):
                    yield _episode(path, rows, order_column, seen)
                    rows = []
                rows.append(row)
                if bar is not None:
                    bar.update(1)
        if rows:
            yield _episode(path, rows, order_column, seen)


def _episode(path: Path, rows: list[dict], order_column: str, seen: set) -> Episode:
    episode = Episode(path, rows)
    if episode.key in seen:
        raise InputError(path, "episode_id", f"episode {episode.name}: its rows are not together")
    seen.add(episode.key)
    order = [row[order_column] for row in rows]
    if order != list(range(len(rows))):
        raise InputError(path, order_column, f"episode {episode.name}: rows numbered {order[:6]}..., "
                                             f"expected 0, 1, 2, ...")
    return episode


def image_suffix(data: bytes, path: Path, field: str) -> str:
    """The file name suffix of encoded image ``data`` (".jpg", ".png", ".webp"); InputError naming ``path``
    and ``field`` for bytes that are none of these."""
    for magic, suffix in _SUFFIXES:
        if data.startswith(magic):
            return suffix
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return ".webp"
    raise InputError(path, field, "not a JPEG, PNG or WebP image")


def scene_name(scene_id: str) -> str:
    """The scene's name as VLN-CE code takes it, the folder of the mesh (``scene_id.split("/")[-2]``:
    "mp3d/17DRP5sb8fy/17DRP5sb8fy.glb" -> "17DRP5sb8fy"); the file's stem for a bare file name."""
    parts = scene_id.split("/")
    return parts[-2] if len(parts) >= 2 else Path(scene_id).stem


@dataclass(frozen=True)
class TrainedOn:
    """The sensor and granularity a trainer's published data and configs use (``source`` names the file), which
    ``mismatch`` compares with a build's."""

    trainer: str
    width_px: int
    height_px: int
    hfov_deg: float
    per_primitive: bool  # a frame after every primitive action (table frames), not per merged step
    source: str
    preset: str  # the recipe with this sensor
    # R2R-CE's, habitat-lab's defaults, which all three trainers' configs keep
    sensor_height_m: float = 1.25
    forward_step_m: float = 0.25
    turn_step_deg: float = 15.0

    def mismatch(self, description: DatasetDescription) -> str | None:
        """One line saying how the build's camera or granularity differs from this, or None when it does not."""
        camera, actions = description.recipe["camera"], description.recipe["actions"]
        differences = []
        if (camera["width"], camera["height"], camera["hfov_deg"]) != (self.width_px, self.height_px, self.hfov_deg):
            differences.append(f"its camera is {camera['width']}x{camera['height']} HFOV {camera['hfov_deg']:g}, "
                               f"{self.trainer} trained on {self.width_px}x{self.height_px} HFOV {self.hfov_deg:g}")
        if camera["sensor_height_m"] != self.sensor_height_m:
            differences.append(f"its camera is {camera['sensor_height_m']:g} m high, {self.trainer} trained at "
                               f"{self.sensor_height_m:g} m")
        if (actions["forward_step_m"], actions["turn_step_deg"]) != (self.forward_step_m, self.turn_step_deg):
            differences.append(f"its primitives are {actions['forward_step_m'] * 100:g} cm / "
                               f"{actions['turn_step_deg']:g} degrees, {self.trainer} trained on "
                               f"{self.forward_step_m * 100:g} cm / {self.turn_step_deg:g} degrees")
        if self.per_primitive and "frames" not in description.tables:
            differences.append(f"it has a frame per merged step, {self.trainer} trained on a frame after every "
                               "primitive action (output.frames_table: true)")
        if not differences:
            return None
        return (f"dataset {description.name!r}: {'; '.join(differences)} ({self.source}; recipe {self.preset} "
                "has that sensor)")
