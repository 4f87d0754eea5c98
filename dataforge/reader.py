"""Random access to a built dataset's rows, for training loops that shuffle:

    ds = dataforge.open("build/demo")                  # the steps table; table="reasoning", split="val_seen"
    ds = dataforge.open("s3://bucket/vln/demo")        # on object storage (AWS_ENDPOINT_URL and friends)
    len(ds); row = ds[17]                              # a dict; image columns hold the encoded bytes
    row = ds.lookup("val_seen/1/3")                    # by sample_id
    row = ds.get(17, decode=True)                      # images decoded (see ``decode``)
    ds = dataforge.open("build/demo", balanced=True)   # each row as often as recipe.rebalance asks
    batches = dataforge.loader(ds, batch_size=16)      # a torch DataLoader (dataforge.torch_reader)
    ds.description.tables["steps"].image_columns       # the DatasetDescription of meta/info.json

A row costs one row-group read (a few MB with the default ``output.row_group_bytes``); the last row group
read is kept, so neighbouring rows are free. The row index (which file, row group and row each position is)
is built once per process from the Parquet footers (and the ``split`` column when filtering); Parquet files
are opened lazily and again after a fork, so a ``torch.utils.data.DataLoader``'s workers each read with
their own handles (see ``dataforge.torch_reader``). History stored as references (``history.storage:
reference``, ``history`` empty) is filled in from the episode's earlier rows, or from its rows of table
frames when the history is of frames (``history.source: primitive``: column ``history_frames``).
"""
from __future__ import annotations

import os

import numpy as np
import pyarrow.parquet as pq

from .dataset_check import checked_dataset, reading_rows
from .description import DEFAULT_TABLE, DatasetDescription
from .errors import InputError
from .images import decode_image
from .storage import open_storage


def open(dataset_dir, table: str = DEFAULT_TABLE, split: str | None = None,  # noqa: A001
         storage_options: dict | None = None, balanced: bool = False, verify_hashes: bool = False) -> "Dataset":
    """The rows of ``table`` ("steps" or "reasoning") of the build in ``dataset_dir`` (a folder, or an object
    store URI such as ``s3://bucket/prefix`` with ``storage_options`` as in a recipe), only those of the
    episode split ``split`` when given; with ``balanced`` (steps of a build with ``rebalance``) each row as
    many times as the balance index ``meta/balance.parquet`` lists it (``dataforge.balance``). The folder is
    checked against its manifest first (``dataset_check.checked_dataset``; every file's sha256 too with
    ``verify_hashes``): InputError naming what is missing or differs."""
    return Dataset(dataset_dir, table, split, storage_options, balanced, verify_hashes)


def decode(value):
    """An image column's value (bytes, or a list of bytes) -> (H, W, 3) uint8 RGB arrays; a 16-bit depth PNG
    -> (H, W) int32 millimetres (0 = no hit), never uint16, which torch and most code do not compute with."""
    if isinstance(value, list):
        return [decode(v) for v in value]
    image = decode_image(value)
    return image.astype(np.int32) if image.dtype == np.uint16 else image


class Dataset:
    """The rows of one table of a build, by position or by ``sample_id``."""

    def __init__(self, dataset_dir, table: str = DEFAULT_TABLE, split: str | None = None,
                 storage_options: dict | None = None, balanced: bool = False, verify_hashes: bool = False,
                 description: DatasetDescription | None = None):
        """``description``: the dataset's, already checked (another table of a dataset open here)."""
        self._location, self._storage_options = dataset_dir, storage_options
        self.storage = open_storage(dataset_dir, storage_options)
        self.dir = self.storage.location
        self.description = description or checked_dataset(self.storage, hashes=verify_hashes)[0]
        if table not in self.description.tables:
            raise InputError(f"{self.dir}/meta/info.json", "tables",
                             f"no table {table!r}; the build has {sorted(self.description.tables)}")
        self.table, self.split = table, split
        self.info = self.description.tables[table]
        self.files = self.storage.glob(self.info.path)  # relative to the dataset folder
        self._image_columns = set(self.info.image_columns)
        self._handles: dict[int, pq.ParquetFile] = {}
        self._pid = os.getpid()
        self._cached: tuple[tuple[int, int], list[dict]] | None = None
        self._places = self._index(self.files, split)
        self._by_id: dict[str, int] | None = None
        self._frames: Dataset | None = None  # table frames, opened when a row's history refers to it
        if split is not None and not len(self._places):
            raise InputError(f"{self.dir}/meta/info.json", "split", f"no rows of split {split!r} in {table}; its "
                             f"splits are {', '.join(self._splits()) or 'none (no rows)'}")
        self.balanced = balanced
        if balanced:
            self._places = self._balanced_places()

    def _balanced_places(self) -> np.ndarray:
        """The places of the rows the balance index lists, each as often as it lists it, in its order (rows
        of other splits left out)."""
        balance = self.description.balance
        if self.table != "steps" or balance is None:
            raise InputError(f"{self.dir}/meta/info.json", "balance",
                             f"no balance index of table {self.table}: balanced reads need a build of steps "
                             "with rebalance.by set in the recipe")
        with reading_rows(f"{self.dir}/{balance.file}"):
            index = pq.read_table(self.storage.open_input(balance.file), columns=["sample_id"]).column(0).to_pylist()
        by_id = {sample_id: i for i, sample_id in enumerate(self._column("sample_id"))}
        return self._places[[by_id[s] for s in index if s in by_id]].reshape(-1, 3)

    def _index(self, files: list[str], split: str | None) -> np.ndarray:
        """(n, 3) int64: file, row group and row of each position, in file order."""
        places = []
        for f, name in enumerate(files):
            parquet = pq.ParquetFile(self.storage.open_input(name))  # not kept: a build may have thousands
            for g in range(parquet.num_row_groups):
                if split is None:
                    rows = np.arange(parquet.metadata.row_group(g).num_rows)
                else:
                    with reading_rows(f"{self.dir}/{name}"):
                        splits = parquet.read_row_group(g, columns=["split"]).column(0)
                    splits = splits.to_numpy(zero_copy_only=False)
                    rows = np.flatnonzero(splits == split)
                places.append(np.stack([np.full(len(rows), f), np.full(len(rows), g), rows], axis=1))
        return np.concatenate(places).astype(np.int64) if places else np.zeros((0, 3), np.int64)

    def _splits(self) -> list[str]:
        """The splits the table's rows have, sorted (read from every file: for the message of a wrong split)."""
        return sorted({split for name in self.files
                       for split in pq.read_table(self.storage.open_input(name), columns=["split"]).column(0).to_pylist()})

    def __len__(self) -> int:
        return len(self._places)

    def __getitem__(self, index: int) -> dict:
        return self.get(index)

    def get(self, index: int, decode_images: bool = False) -> dict:
        """Row ``index`` as a dict: image columns hold bytes (a list of bytes for the list columns), or the
        decoded arrays with ``decode_images`` (see ``decode``)."""
        if not -len(self) <= index < len(self):
            raise IndexError(f"row {index} of a {len(self)}-row dataset")
        f, g, r = (int(x) for x in self._places[index])
        row = self._row(f, g, r)
        return {k: decode(v) if k in self._image_columns else v for k, v in row.items()} if decode_images else row

    def lookup(self, sample_id: str, decode_images: bool = False) -> dict:
        """The row whose ``sample_id`` is ``sample_id``; KeyError when this dataset (and split) has none."""
        return self.get(self._position(sample_id), decode_images)

    def _position(self, sample_id: str) -> int:
        if self._by_id is None:  # built on first use, once per process
            self._by_id = {sample_id: i for i, sample_id in enumerate(self._column("sample_id"))}
        if sample_id not in self._by_id:
            raise KeyError(f"no row with sample_id {sample_id!r} in {self.dir} ({self.table})")
        return self._by_id[sample_id]

    def _column(self, name: str) -> list:
        """Column ``name`` of every position, in position order."""
        values = []
        for f in range(len(self.files)):
            parquet = self._file(f)
            with reading_rows(f"{self.dir}/{self.files[f]}"):
                groups = [parquet.read_row_group(g, columns=[name]).column(0).to_pylist()
                          for g in range(parquet.num_row_groups)]
            mine = self._places[self._places[:, 0] == f]
            values += [groups[g][r] for g, r in mine[:, 1:]]
        return values

    def _file(self, f: int) -> pq.ParquetFile:
        if os.getpid() != self._pid:  # a forked worker: its own handles (and S3 client), not the parent's
            self._handles, self._cached, self._pid = {}, None, os.getpid()
            self.storage = open_storage(self._location, self._storage_options)
        if f not in self._handles:
            self._handles[f] = pq.ParquetFile(self.storage.open_input(self.files[f]))
        return self._handles[f]

    def _rows(self, f: int, g: int) -> list[dict]:
        parquet = self._file(f)
        if self._cached is None or self._cached[0] != (f, g):
            with reading_rows(f"{self.dir}/{self.files[f]}"):
                self._cached = ((f, g), parquet.read_row_group(g).to_pylist())
        return self._cached[1]

    def _row(self, f: int, g: int, r: int) -> dict:
        row = dict(self._rows(f, g)[r])
        if self.table == "steps" and not row.get("history"):
            if row.get("history_steps"):
                row["history"] = self._referenced_frames(row)
            elif row.get("history_frames"):
                row["history"] = self._frames_table_images(row)
        return {k: _image_bytes(v) if k in self._image_columns else v for k, v in row.items()}

    def _referenced_frames(self, row: dict) -> list[dict]:
        """The ``rgb`` cells of the history steps of ``row`` (history stored as references): rows of the same
        episode, so of the same split."""
        frames = []
        for step in row["history_steps"]:
            f, g, r = (int(x) for x in self._places[self._position(f"{row['split']}/{row['episode_id']}/{step}")])
            frames.append(self._rows(f, g)[r]["rgb"])
        return frames


    def _frames_table_images(self, row: dict) -> list[dict]:
        """The ``rgb`` cells of table frames' rows of the history frames of ``row``."""
        if self._frames is None:
            self._frames = Dataset(self._location, "frames", self.split, self._storage_options,
                                   description=self.description)
        frames = self._frames
        images = []
        for frame in row["history_frames"]:
            f, g, r = (int(x) for x in frames._places[frames._position(f"{row['split']}/{row['episode_id']}/f{frame}")])
            images.append(frames._rows(f, g)[r]["rgb"])
        return images


def _image_bytes(value):
    """An image cell ``{"bytes", "path"}`` (or a list of them) -> its bytes."""
    return [v["bytes"] for v in value] if isinstance(value, list) else value["bytes"]
