"""Parquet shards: schema metadata that `datasets` decodes, per-column codecs, atomic files."""
import errno
import io
import json
import os

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from PIL import Image

from dataforge.shards import (ShardWriter, arrow_schema, column_codecs, image, images, structs,
                              value, values, write_json_atomic)

FEATURES = [
    value("sample_id", pa.string(), "id"),
    values("position", pa.float64(), "xyz"),
    image("rgb", "frame"),
    images("faces", "faces"),
    structs("labels", [("kind", pa.string()), ("amount", pa.int32())], "labels"),
]


def png_bytes(color) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(np.full((4, 4, 3), color, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def row(i: int) -> dict:
    return {"sample_id": f"s{i}", "position": [0.0, 1.0, float(i)],
            "rgb": {"bytes": png_bytes((i, 0, 0)), "path": None},
            "faces": [{"bytes": png_bytes((0, i, 0)), "path": None}] * 2,
            "labels": [{"kind": "forward", "amount": 75}, {"kind": "stop", "amount": None}]}


def test_image_bytes_are_stored_uncompressed_and_the_rest_with_zstd():
    codecs = column_codecs(arrow_schema(FEATURES))
    assert codecs["rgb.bytes"] == "NONE"
    assert codecs["faces.list.element.bytes"] == "NONE"
    assert codecs["rgb.path"] == "ZSTD"
    assert codecs["sample_id"] == "ZSTD"
    assert codecs["labels.list.element.kind"] == "ZSTD"


def test_written_shard_is_read_by_pyarrow_with_one_row_group_per_budget(tmp_path):
    path = tmp_path / "shard.parquet"
    with ShardWriter(path, arrow_schema(FEATURES), row_group_bytes=2) as writer:
        for i in range(3):
            writer.add(row(i), nbytes=1)
    meta = pq.ParquetFile(path).metadata
    assert meta.num_rows == 3
    assert meta.num_row_groups == 2  # a group closes once 2 bytes of rows are buffered
    table = pq.read_table(path)
    assert table.column("sample_id").to_pylist() == ["s0", "s1", "s2"]
    assert json.loads(table.schema.metadata[b"huggingface"])["info"]["features"]["rgb"] == {"_type": "Image"}


def test_only_the_id_columns_carry_statistics_so_a_filter_on_them_skips_row_groups(tmp_path):
    path = tmp_path / "shard.parquet"
    with ShardWriter(path, arrow_schema(FEATURES), row_group_bytes=1) as writer:  # one row per group
        for i in range(3):
            writer.add(row(i), nbytes=1)
    meta = pq.ParquetFile(path).metadata
    group = meta.row_group(1)
    stats = {group.column(c).path_in_schema: group.column(c).statistics for c in range(group.num_columns)}
    assert (stats["sample_id"].min, stats["sample_id"].max) == ("s1", "s1")
    assert stats["rgb.bytes"] is None and stats["position.list.element"] is None
    assert group.column(0).has_column_index and group.column(0).has_offset_index  # the page index

    import pyarrow.dataset as pads
    fragment = next(pads.dataset(path).get_fragments())
    kept = fragment.split_by_row_group(filter=pads.field("sample_id") == "s2")
    assert [g.row_groups[0].id for g in kept] == [2]


def test_datasets_decodes_images_and_lists_of_images(tmp_path):
    datasets = pytest.importorskip("datasets")
    path = tmp_path / "shard.parquet"
    with ShardWriter(path, arrow_schema(FEATURES), row_group_bytes=1 << 20) as writer:
        writer.add(row(7), nbytes=1)
    ds = datasets.load_dataset("parquet", data_files=str(path), split="train")
    sample = ds[0]
    assert isinstance(sample["rgb"], Image.Image)
    assert np.asarray(sample["rgb"])[0, 0].tolist() == [7, 0, 0]
    assert [np.asarray(f)[0, 0].tolist() for f in sample["faces"]] == [[0, 7, 0], [0, 7, 0]]
    assert sample["labels"][0] == {"kind": "forward", "amount": 75}


def test_a_failed_shard_leaves_nothing_behind(tmp_path):
    path = tmp_path / "shard.parquet"
    with pytest.raises(RuntimeError):
        with ShardWriter(path, arrow_schema(FEATURES), row_group_bytes=1) as writer:
            writer.add(row(0), nbytes=1)
            [temp] = tmp_path.iterdir()
            assert temp.name.startswith(".shard.parquet.") and temp.name.endswith(".tmp")
            raise RuntimeError("killed")
    assert list(tmp_path.iterdir()) == []


def test_json_is_written_whole(tmp_path):
    write_json_atomic(tmp_path / "meta" / "x.json", {"b": 1, "a": [1, 2]})
    assert json.loads((tmp_path / "meta" / "x.json").read_text()) == {"a": [1, 2], "b": 1}
    assert [p.name for p in (tmp_path / "meta").iterdir()] == ["x.json"]


def disk_full(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_json_that_does_not_fit_on_the_disk_leaves_no_temporary_file(tmp_path, monkeypatch):
    monkeypatch.setattr("dataforge.shards.fsync_rename", disk_full)  # the text is written, its fsync fails
    with pytest.raises(OSError, match="No space left on device"):
        write_json_atomic(tmp_path / "info.json", {"a": 1})
    assert list(tmp_path.iterdir()) == []


def test_a_shard_whose_last_row_group_does_not_fit_is_neither_renamed_nor_left(tmp_path, monkeypatch):
    path = tmp_path / "shard.parquet"
    with pytest.raises(OSError, match="No space left on device"):
        with ShardWriter(path, arrow_schema(FEATURES), row_group_bytes=10**9) as writer:
            writer.add(row(0), nbytes=1)
            monkeypatch.setattr(writer, "flush", disk_full)  # the flush on a clean exit fails
    assert list(tmp_path.iterdir()) == []
