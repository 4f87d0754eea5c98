"""Helpers of the export tests: the steps of a build as plain rows, files of a folder with their bytes."""
from pathlib import Path

import pyarrow.parquet as pq

from dataforge.description import DatasetDescription


def table_rows(dataset_dir: Path, table: str, columns: list[str]) -> list[dict]:
    """Every row of ``table`` (``columns`` only), files in name order."""
    info = DatasetDescription.read(dataset_dir).tables[table]
    return [row for path in sorted(Path(dataset_dir).glob(info.path))
            for row in pq.read_table(path, columns=columns).to_pylist()]


def folder_bytes(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` by its relative path, with its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(Path(folder).rglob("*")) if p.is_file()}


PRIMITIVE_OF = {"forward": 1, "left": 2, "right": 3}


def primitive_actions(merged: list[dict], forward_step_cm: float = 25.0, turn_step_deg: float = 15.0) -> list[int]:
    """Merged action labels ``{kind, amount}`` of an episode's steps, stop last, as primitive action ids."""
    ids = []
    for label in merged[:-1]:
        step = forward_step_cm if label["kind"] == "forward" else turn_step_deg
        ids += [PRIMITIVE_OF[label["kind"]]] * round(label["amount"] / step)
    return ids


def with_frames_table(dataset_dir: Path, target: Path) -> Path:
    """A copy of the build in ``dataset_dir`` at ``target`` with a ``frames`` table as the primitive-frames
    contract has it: per episode one row per primitive action (frame 0 the start pose, ``action`` the primitive
    that led to the frame, -1 at frame 0, no frame for the final stop), the primitives expanded from the steps'
    merged actions; each frame a 16x16 PNG of one grey level, ``frame_index`` of the episode."""
    import json
    import shutil

    import numpy as np
    import pyarrow as pa

    from dataforge.images import encode_image

    shutil.copytree(dataset_dir, target)
    ids = ["sample_id", "split", "scene_id", "episode_id", "trajectory_id", "instruction"]
    steps = table_rows(target, "steps", ids + ["step", "actions"])
    rows = []
    for key in dict.fromkeys((r["split"], r["episode_id"]) for r in steps):
        episode = [r for r in steps if (r["split"], r["episode_id"]) == key]
        actions = [-1] + primitive_actions([r["actions"][0] for r in episode])
        for i, action in enumerate(actions):
            grey = np.full((16, 16, 3), (7 * i) % 256, np.uint8)
            rows.append({**{k: episode[0][k] for k in ids}, "sample_id": f"{key[0]}/{key[1]}/f{i}",
                         "frame_index": i, "action": action, "step": 0, "position": [0.0, 0.0, 0.0],
                         "rotation": [0.0, 0.0, 0.0, 1.0],
                         "rgb": {"bytes": encode_image(grey, "png"), "path": None}})
    (target / "data" / "frames").mkdir()
    pq.write_table(pa.Table.from_pylist(rows), target / "data" / "frames" / "shard-00000.parquet",
                   row_group_size=16)
    info = json.loads((target / "meta" / "info.json").read_text())
    types = {"frame_index": "int32", "action": "int32", "step": "int32", "position": "list<item: double>",
             "rotation": "list<item: double>", "rgb": "struct<bytes: binary, path: string>"}
    features = {name: {"dtype": types.get(name, "string"), "hf": {"_type": "Image"} if name == "rgb" else
                       {"dtype": "string", "_type": "Value"}, "description": name} for name in rows[0]}
    info["tables"]["frames"] = {"path": "data/frames/*.parquet", "features": features}
    (target / "meta" / "info.json").write_text(json.dumps(info))
    return target
