"""A PyTorch ``Dataset`` of one training task over dataforge shards, with pyarrow, PIL, numpy and torch only.

    from torch_dataset import TaskDataset
    data = TaskDataset("build/demo", "action")      # any task in meta/info.json "tasks"
    prompt, images, target = data[0]
    # prompt: str with one "<image>" per input image (history oldest first, then the current frame)
    # images: uint8 tensor (N, 3, H, W) in that order
    # target: str for "action" (the next actions) and "instruction_reasoning" (the instruction),
    #         uint8 tensor (F, 3, h, w) for the panorama tasks (F = 4 cube faces or 1 equirect)
    loader = torch.utils.data.DataLoader(data, batch_size=None, sampler=data.row_group_order(seed=0))

There is one item per row and prompt variant of the task (``with_instruction=None``); ``True`` or ``False``
keeps only prompts with or without the instruction. Items are read a Parquet row group at a time (the last
one is kept), so visiting them in ``row_group_order`` reads each row group once per epoch. History stored
as references (``history.storage: reference``) is looked up in the episode's earlier rows.
"""
from __future__ import annotations

import io
import json
import random
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from PIL import Image

IMAGE_TOKEN = "<image>"


class TaskDataset(torch.utils.data.Dataset):
    """Items ``(prompt, images, target)`` of ``task`` from the dataset folder ``dataset_dir``."""

    def __init__(self, dataset_dir, task: str, with_instruction: bool | None = None):
        dataset_dir = Path(dataset_dir)
        info = json.loads((dataset_dir / "meta" / "info.json").read_text())
        if task not in info["tasks"]:
            raise ValueError(f"the dataset has no task {task!r}; it has {sorted(info['tasks'])}")
        spec = info["tasks"][task]
        self.task, self.inputs, self.target = task, spec["inputs"], spec["target"]
        table = spec.get("table", "steps")
        manifest = json.loads((dataset_dir / "meta" / "manifest.json").read_text())
        self.files = [dataset_dir / shard["files"][table]["path"]
                      for shard in sorted(manifest["shards"], key=lambda s: s["index"])]
        self.image_target = holds_images(info["tables"][table]["features"][self.target])
        self.items: list[tuple[int, int, int, str, str | None]] = []  # file, row group, row, prompt, text target
        self.rgb_at: dict[tuple[str, str, int], tuple[int, int, int]] = {}  # (split, episode, step) -> place
        for f, path in enumerate(self.files):
            self._index(f, pq.ParquetFile(path), table, with_instruction)
        self._cached: tuple[tuple[int, int], list[dict]] | None = None

    def _index(self, f: int, parquet: pq.ParquetFile, table: str, with_instruction: bool | None) -> None:
        columns = ["split", "episode_id"] + (["step", "prompts"] if table == "steps" else ["prompt"])
        if not self.image_target:
            columns.append(self.target)
        for g in range(parquet.num_row_groups):
            for r, row in enumerate(parquet.read_row_group(g, columns=columns).to_pylist()):
                text_target = None if self.image_target else row[self.target]
                if table == "steps":
                    self.rgb_at[(row["split"], row["episode_id"], row["step"])] = (f, g, r)
                    self.items += [(f, g, r, p["text"], text_target) for p in row["prompts"] if p["task"] == self.task
                                   and with_instruction in (None, p["with_instruction"])]
                else:
                    self.items.append((f, g, r, row["prompt"], text_target))

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, index: int):
        f, g, r, prompt, text_target = self.items[index]
        row = self._row_group(f, g)[r]
        images = [image for column in self.inputs for image in self._images(row, column)]
        if len(images) != prompt.count(IMAGE_TOKEN):
            raise ValueError(f"{row['sample_id']}: {len(images)} images for {prompt.count(IMAGE_TOKEN)} {IMAGE_TOKEN}")
        target = _tensor(self._images(row, self.target)) if self.image_target else text_target
        return prompt, _tensor(images), target

    def row_group_order(self, seed: int = 0) -> list[int]:
        """Every item index once: row groups in random order, items in random order within each."""
        rng = random.Random(seed)
        groups: dict[tuple[int, int], list[int]] = {}
        for i, (f, g, *_) in enumerate(self.items):
            groups.setdefault((f, g), []).append(i)
        order = []
        for key in rng.sample(sorted(groups), len(groups)):
            order += rng.sample(groups[key], len(groups[key]))
        return order

    def _row_group(self, f: int, g: int) -> list[dict]:
        if self._cached is None or self._cached[0] != (f, g):
            self._cached = ((f, g), pq.ParquetFile(self.files[f]).read_row_group(g).to_pylist())
        return self._cached[1]

    def _images(self, row: dict, column: str) -> list[np.ndarray]:
        if column == "history" and row["history_steps"] and not row["history"]:  # stored as references
            places = [self.rgb_at[(row["split"], row["episode_id"], s)] for s in row["history_steps"]]
            return [_decode(self._row_group(f, g)[r]["rgb"]) for f, g, r in places]
        value = row[column]
        return [_decode(image) for image in (value if isinstance(value, list) else [value])]


def holds_images(feature: dict) -> bool:
    """Whether a column of meta/info.json ``tables.<table>.features`` holds an image or a list of images, read
    off its Hugging Face feature: ``{"_type": "Image"}``, or a ``Sequence`` of those."""
    hf = feature["hf"]
    return isinstance(hf, dict) and (hf.get("_type") == "Image" or
                                     (hf.get("_type") == "Sequence" and hf["feature"].get("_type") == "Image"))


def _decode(image: dict) -> np.ndarray:
    """An image cell ``{"bytes", "path"}`` -> (H, W, 3) uint8 RGB."""
    return np.asarray(Image.open(io.BytesIO(image["bytes"])).convert("RGB"))


def _tensor(images: list[np.ndarray]) -> torch.Tensor:
    """Same-sized (H, W, 3) uint8 images -> (N, 3, H, W) uint8 tensor."""
    return torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).contiguous()
