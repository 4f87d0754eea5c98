"""PyTorch batches of a build: a ``DataLoader`` with the collate its history needs, or items of a fixed length
that PyTorch's default collate takes:

    import dataforge
    loader = dataforge.loader("build/demo", batch_size=16, shuffle=True, num_workers=4,
                              columns=["rgb", "history", "actions_text"])     # a torch DataLoader
    batch = next(iter(loader))
    batch["rgb"]           # (B, 3, H, W) uint8
    batch["history"]       # (B, N, 3, H, W) uint8, N = the recipe's history.frames; zeros where padded
    batch["history_mask"]  # (B, N) bool, True where a frame is real (frames oldest first, padding last)
    batch["pano_depth_mm"] # (B, F, H, W) int32 millimetres (or float32 metres with depth_unit="m")
    batch["actions_text"]  # list of B strings; numbers become tensors, everything else lists

    data = TorchDataset(dataforge.open("build/demo"), columns=[...])          # the same, by hand:
    torch.utils.data.DataLoader(data, batch_size=16, collate_fn=data.collate)
    data = TorchDataset(dataforge.open("build/demo"), columns=[...], fixed_history=True)
    torch.utils.data.DataLoader(data, batch_size=16)    # each item padded to N frames with its history_mask

Early steps have fewer than N history frames (``history.policy: pad``), which PyTorch's default collate
cannot stack: ``collate`` pads them, or ``fixed_history`` pads each item. Columns whose values are lists of
records with nulls (``actions``, ``prompts``) are lists in a batch; leave them out of ``columns`` under the
default collate, which refuses them. Each DataLoader worker reads with its own file handles
(``dataforge.reader``).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

try:
    import torch
except ImportError:  # torch is optional: only this module needs it
    raise ImportError("dataforge.torch_reader needs the package torch (pip install torch)") from None

from .description import DEFAULT_TABLE
from .reader import Dataset

HISTORY = "history"
DEPTH_UNITS = {"mm": None, "m": 1e-3}  # 16-bit depth PNG values are millimetres


def loader(dataset, batch_size: int = 1, columns: Sequence[str] | None = None, depth_unit: str = "mm",
           table: str = DEFAULT_TABLE, split: str | None = None, balanced: bool = False,
           **dataloader_options) -> torch.utils.data.DataLoader:
    """A ``torch.utils.data.DataLoader`` of the decoded rows of ``dataset`` (a ``dataforge.open`` Dataset, or
    the build's folder or URI with ``table``, ``split`` and ``balanced`` as ``dataforge.open`` takes them),
    batched by ``TorchDataset.collate``; ``dataloader_options`` (shuffle, num_workers, ...) go to the
    DataLoader."""
    if not isinstance(dataset, Dataset):
        dataset = Dataset(dataset, table, split, balanced=balanced)
    data = TorchDataset(dataset, columns, depth_unit)
    return torch.utils.data.DataLoader(data, batch_size=batch_size, collate_fn=data.collate, **dataloader_options)


class TorchDataset(torch.utils.data.Dataset):
    """Decoded rows of ``dataset`` (only ``columns`` when given), with ``collate`` for its history length;
    with ``fixed_history`` each item is already what ``collate`` makes of it, one row without the batch
    dimension (``history`` padded to N frames, ``history_mask``), for PyTorch's default collate."""

    def __init__(self, dataset: Dataset, columns: Sequence[str] | None = None, depth_unit: str = "mm",
                 fixed_history: bool = False):
        unknown = sorted(set(columns or ()) - set(dataset.info.features))
        if unknown:
            raise ValueError(f"no column {unknown} in {dataset.table}; it has {sorted(dataset.info.features)}")
        self.dataset, self.columns = dataset, list(columns) if columns else None
        recipe = dataset.description.recipe
        frame = (recipe["camera"]["height"], recipe["camera"]["width"], 3)  # history frames are rgb frames
        self.collate = HistoryCollate(recipe["history"]["frames"], frame, depth_unit)
        self.fixed_history = fixed_history

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> dict:
        row = self.dataset.get(index, decode_images=True)
        row = row if self.columns is None else {c: row[c] for c in self.columns}
        if not self.fixed_history:
            return row
        return {key: value[0] for key, value in self.collate([row]).items()}  # a batch of one, unbatched


class HistoryCollate:
    """Batches decoded rows: images to tensors channel-first, ``history`` padded to ``frames`` with
    ``history_mask`` (frames of ``frame_shape`` (H, W, 3)); 16-bit depth (int32 mm) stays int32 or becomes
    float32 metres (``depth_unit="m"``)."""

    def __init__(self, frames: int, frame_shape: tuple[int, int, int], depth_unit: str = "mm"):
        if depth_unit not in DEPTH_UNITS:
            raise ValueError(f"depth_unit must be one of {sorted(DEPTH_UNITS)}, got {depth_unit!r}")
        self.frames, self.frame_shape, self.scale = frames, tuple(frame_shape), DEPTH_UNITS[depth_unit]

    def __call__(self, rows: list[dict]) -> dict:
        batch = {}
        for key in rows[0]:
            values = [row[key] for row in rows]
            if key == HISTORY:
                batch[HISTORY], batch["history_mask"] = self._history(values)
            else:
                batch[key] = self._stack(values)
        return batch

    def _history(self, histories: list[list[np.ndarray]]):
        """(B, frames, ...) frames, zero after each row's own, and the (B, frames) bool mask of real ones."""
        longest = max(len(h) for h in histories)
        if longest > self.frames:
            raise ValueError(f"a row has {longest} history frames, more than the {self.frames} to pad to")
        padded = np.zeros((len(histories), self.frames) + self.frame_shape, np.uint8)
        mask = np.zeros((len(histories), self.frames), bool)
        for b, frames in enumerate(histories):
            if frames:
                padded[b, :len(frames)] = np.stack(frames)
            mask[b, :len(frames)] = True
        return _channels_first(torch.from_numpy(padded)), torch.from_numpy(mask)

    def _stack(self, values: list):
        first = values[0]
        if isinstance(first, list) and first and isinstance(first[0], np.ndarray):  # a list of images
            return self._images(np.stack([np.stack(v) for v in values]))
        if isinstance(first, np.ndarray):
            return self._images(np.stack(values))
        if isinstance(first, (bool, int, float)) or (isinstance(first, list) and first
                                                      and isinstance(first[0], (int, float))
                                                      and all(len(v) == len(first) for v in values)):
            return torch.tensor(values)
        return values

    def _images(self, stacked: np.ndarray) -> torch.Tensor:
        if stacked.dtype == np.uint8:  # (..., H, W, 3) RGB
            return _channels_first(torch.from_numpy(stacked))
        depth = torch.from_numpy(stacked)  # (..., H, W) int32 millimetres
        return depth if self.scale is None else depth.to(torch.float32) * self.scale


def _channels_first(images: torch.Tensor) -> torch.Tensor:
    """(..., H, W, C) -> (..., C, H, W), contiguous."""
    return images.movedim(-1, -3).contiguous()
