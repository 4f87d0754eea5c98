"""Parquet shards: features declared once, atomic files, content hashes.

Images are ``struct<bytes: binary, path: string>`` with the Hugging Face ``datasets`` feature metadata, so
``datasets`` decodes them to PIL images; image bytes are stored uncompressed (they are already JPEG/PNG/WebP),
every other column with zstd. Row groups are small (``output.row_group_bytes``, a few MB) so that a shuffled
read decodes a few MB, not a whole shard; the id columns (``ID_COLUMNS``) alone carry statistics and a page
index, so that a filter on them (pyarrow, DuckDB, Polars) skips the row groups that cannot hold the id: rows
are in episode and step order within a shard. A file is written under a hidden temporary name (dot prefix), fsynced and
renamed into place, so no reader ever sees a partial shard.
"""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import pyarrow as pa
import pyarrow.parquet as pq

IMAGE_TYPE = pa.struct([("bytes", pa.binary()), ("path", pa.string())])
HF_IMAGE = {"_type": "Image"}
HF_IMAGES = {"feature": HF_IMAGE, "_type": "Sequence"}
ID_COLUMNS = ("sample_id", "episode_id", "step")  # the columns written with min/max statistics


@dataclass(frozen=True)
class Feature:
    """One column: its Arrow type, its Hugging Face feature (JSON form) and what it holds."""

    name: str
    arrow_type: pa.DataType
    hf: Any
    description: str


def value(name: str, arrow_type: pa.DataType, description: str) -> Feature:
    """A scalar column (string, integer, float, bool)."""
    return Feature(name, arrow_type, {"dtype": _hf_dtype(arrow_type), "_type": "Value"}, description)


def values(name: str, arrow_type: pa.DataType, description: str) -> Feature:
    """A list-of-scalars column."""
    return Feature(name, pa.list_(arrow_type),
                   {"feature": {"dtype": _hf_dtype(arrow_type), "_type": "Value"}, "_type": "Sequence"},
                   description)


def image(name: str, description: str) -> Feature:
    """An encoded image column."""
    return Feature(name, IMAGE_TYPE, HF_IMAGE, description)


def images(name: str, description: str) -> Feature:
    """A list-of-encoded-images column (history frames, panorama faces)."""
    return Feature(name, pa.list_(IMAGE_TYPE), HF_IMAGES, description)


def structs(name: str, fields: list[tuple[str, pa.DataType]], description: str) -> Feature:
    """A list-of-structs column; written in the list-of-dict form that every ``datasets`` version reads."""
    arrow = pa.list_(pa.struct(fields))
    hf = [{key: {"dtype": _hf_dtype(t), "_type": "Value"} for key, t in fields}]
    return Feature(name, arrow, hf, description)


_HF_DTYPES = {pa.string(): "string", pa.binary(): "binary", pa.bool_(): "bool", pa.int32(): "int32",
              pa.int64(): "int64", pa.float32(): "float32", pa.float64(): "float64"}


def _hf_dtype(arrow_type: pa.DataType) -> str:
    return _HF_DTYPES[arrow_type]


def arrow_schema(features: Iterable[Feature]) -> pa.Schema:
    """The Arrow schema of ``features`` with the ``huggingface`` metadata that ``datasets`` reads."""
    features = list(features)
    hf = {"info": {"features": {f.name: f.hf for f in features}}}
    return pa.schema([(f.name, f.arrow_type) for f in features],
                     metadata={b"huggingface": json.dumps(hf, sort_keys=True).encode()})


def column_codecs(schema: pa.Schema) -> dict[str, str]:
    """Parquet leaf paths -> codec: ``NONE`` for image bytes, ``ZSTD`` for everything else."""
    codecs: dict[str, str] = {}

    def walk(prefix: str, t: pa.DataType, in_image: bool):
        if t == IMAGE_TYPE:
            for sub in t:
                walk(f"{prefix}.{sub.name}", sub.type, True)
        elif pa.types.is_list(t):
            walk(f"{prefix}.list.element", t.value_type, in_image)
        elif pa.types.is_struct(t):
            for sub in t:
                walk(f"{prefix}.{sub.name}", sub.type, in_image)
        else:
            codecs[prefix] = "NONE" if in_image and pa.types.is_binary(t) else "ZSTD"

    for field in schema:
        walk(field.name, field.type, False)
    return codecs


TEMP_PATTERN = ".*.tmp"  # the hidden name a file is written under before it is renamed into place


def hidden_temp_path(path: Path) -> Path:
    """A hidden name, unique to this writer, that a file is written under before it is renamed to ``path``:
    two attempts at the same shard (a Ray retry racing its first try) never rename each other's half file."""
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")


def fsync_rename(temp: Path, final: Path) -> None:
    """Make ``temp`` durable, then atomically give it the name ``final`` (and make the rename durable)."""
    with open(temp, "rb") as f:
        os.fsync(f.fileno())
    os.replace(temp, final)
    dir_fd = os.open(final.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path``, complete or not at all."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temp = hidden_temp_path(path)
    try:
        temp.write_text(text)
        fsync_rename(temp, path)
    finally:  # after the rename there is nothing left at the temporary name; after a failure (a full disk), a part
        temp.unlink(missing_ok=True)


def json_text(data: Any) -> str:
    """``data`` as the indented, key-sorted JSON of every metadata file."""
    return json.dumps(data, indent=2, sort_keys=True) + "\n"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as indented, key-sorted JSON, complete or not at all."""
    write_text_atomic(path, json_text(data))


def dataset_hash(records: list[dict]) -> str:
    """Content hash of a dataset: sha256 over its shards' file hashes (``records``: the manifest's shard
    records) in shard order."""
    h = hashlib.sha256()
    for record in sorted(records, key=lambda r: r["index"]):
        for kind in sorted(record["files"]):
            h.update(record["files"][kind]["sha256"].encode())
    return h.hexdigest()


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class ShardWriter:
    """Writes rows to one Parquet file, a row group whenever ``row_group_bytes`` of rows are buffered.

    Use as a context manager: on a clean exit the file is fsynced and renamed into place; on an exception the
    hidden temporary file is removed and nothing is left behind.
    """

    def __init__(self, path: Path, schema: pa.Schema, row_group_bytes: int):
        self.path = Path(path)
        self.schema = schema
        self.row_group_bytes = row_group_bytes
        self.rows = 0
        self._buffer: list[dict] = []
        self._buffered_bytes = 0
        self._temp = hidden_temp_path(self.path)
        self._writer: pq.ParquetWriter | None = None

    def __enter__(self) -> "ShardWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = pq.ParquetWriter(
            self._temp, self.schema, compression=column_codecs(self.schema),
            use_dictionary=False, write_statistics=[c for c in ID_COLUMNS if c in self.schema.names],
            write_page_index=True)
        return self

    def add(self, row: dict, nbytes: int) -> None:
        """Buffer one row whose image payload is about ``nbytes``; flush a row group when the buffer is full."""
        self._buffer.append(row)
        self._buffered_bytes += nbytes
        if self._buffered_bytes >= self.row_group_bytes:
            self.flush()

    def flush(self) -> None:
        if self._buffer:
            self._writer.write_table(pa.Table.from_pylist(self._buffer, schema=self.schema))
            self.rows += len(self._buffer)
            self._buffer, self._buffered_bytes = [], 0

    def __exit__(self, exc_type, exc, tb):
        try:
            if exc_type is None:
                self.flush()
            self._writer.close()
            if exc_type is None:
                fsync_rename(self._temp, self.path)
        finally:  # a failed flush, close or rename (a full disk) leaves no part behind, nor renames one into place
            self._temp.unlink(missing_ok=True)
        return False
