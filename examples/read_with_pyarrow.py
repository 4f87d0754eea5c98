"""Read a dataforge dataset with plain pyarrow, PIL and numpy (no dataforge import).

    python examples/read_with_pyarrow.py build/demo [--episode 3]

Prints rows per split and scene, one episode's steps with their next actions, and the depth in metres at
the centre of that episode's first front face (or equirect), decoded from the colour-mapped PNG with the palette that
meta/info.json records.
"""
from __future__ import annotations

import argparse
import io
import json
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
from PIL import Image


def open_table(dataset_dir, table: str = "steps") -> ds.Dataset:
    """All shards of ``table`` ("steps" or "reasoning") as one pyarrow dataset (hidden temp files are ignored)."""
    return ds.dataset(Path(dataset_dir) / "data" / table, format="parquet")


def rows_per(dataset: ds.Dataset, column: str) -> dict[str, int]:
    """Row count per value of ``column`` (e.g. "split", "scene_id"), read from that column alone."""
    counts = dataset.to_table(columns=[column]).group_by(column).aggregate([([], "count_all")])
    return dict(sorted(zip(counts[column].to_pylist(), counts["count_all"].to_pylist())))


def decode_rgb(image: dict) -> np.ndarray:
    """An image cell ``{"bytes", "path"}`` -> (H, W, 3) uint8 RGB."""
    return np.asarray(Image.open(io.BytesIO(image["bytes"])).convert("RGB"))


def depth_metres(rgb: np.ndarray, encoding: dict) -> np.ndarray:
    """(H, W, 3) uint8 colour-mapped depth -> (H, W) float32 metres, 0 where nothing was hit, with the
    ``depth_encoding`` of meta/info.json: each pixel takes its palette index i (the nearest colour; exact for
    PNG), n = i / (L - 1), then the mode's formula maps n in [0, 1] to metres between dmin and dmax."""
    palette = np.asarray(encoding["palette"], np.int32)
    pixels = rgb.reshape(-1, 3).astype(np.int32)
    colours, inverse = np.unique(pixels, axis=0, return_inverse=True)
    index = np.argmin(((colours[:, None, :] - palette[None]) ** 2).sum(-1), axis=1)
    n = index[inverse.ravel()].reshape(rgb.shape[:2]) / (len(palette) - 1)
    dmin, dmax = encoding["dmin"], encoding["dmax"]
    if encoding["mode"] == "linear":
        metres = dmin + n * (dmax - dmin)
    elif encoding["mode"] == "inverse":
        metres = 1.0 / (1.0 / dmin + n * (1.0 / dmax - 1.0 / dmin))
    else:  # log
        metres = dmin * (dmax / dmin) ** n
    no_hit = np.all(rgb == np.asarray(encoding["no_hit_rgb"], np.uint8), axis=-1)
    return np.where(no_hit, 0.0, metres).astype(np.float32)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", help="folder of a built dataset")
    parser.add_argument("--episode", help="episode id to show (default: the first row's)")
    args = parser.parse_args(argv)

    steps = open_table(args.dataset)
    print(f"{steps.count_rows()} step rows in {len(steps.files)} files")
    for column in ("split", "scene_id"):
        for value, count in rows_per(steps, column).items():
            print(f"  {column} {value}: {count} rows")

    episode = args.episode or steps.head(1, columns=["episode_id"])["episode_id"][0].as_py()
    table = steps.to_table(columns=["step", "actions_text", "pano_depth"], filter=ds.field("episode_id") == episode)
    table = table.sort_by("step")
    print(f"episode {episode}: {table.num_rows} steps")
    for step, actions in zip(table["step"].to_pylist()[:5], table["actions_text"].to_pylist()):
        print(f"  step {step}: next {actions}")

    info = json.loads((Path(args.dataset) / "meta" / "info.json").read_text())
    faces = info["panorama"]["faces"]
    face = "front" if "front" in faces else faces[0]
    metres = depth_metres(decode_rgb(table["pano_depth"][0].as_py()[faces.index(face)]), info["depth_encoding"])
    h, w = metres.shape
    print(f"step 0 {face} depth: centre {metres[h // 2, w // 2]:.3f} m, "
          f"range {metres[metres > 0].min():.3f}-{metres.max():.3f} m, {np.mean(metres == 0):.1%} no hit")


if __name__ == "__main__":
    main()
