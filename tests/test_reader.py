"""dataforge.open: rows by position and by sample_id, table and split choice, and the PyTorch adapter."""
import numpy as np
import pyarrow.dataset as pads
import pytest

import dataforge
from dataforge.errors import InputError
from dataforge.images import encode_image
from dataforge.reader import decode


def steps_table(dataset_dir, columns):
    return pads.dataset(dataset_dir / "data" / "steps").to_table(columns=columns).to_pylist()


def test_rows_by_position_and_by_sample_id_match_the_shards(eco_cubemap):
    ds = dataforge.open(eco_cubemap)
    rows = steps_table(eco_cubemap, ["sample_id", "step", "actions_text"])
    assert len(ds) == len(rows) == ds.description.counts.steps
    for i in (0, 7, len(ds) - 1, -1):
        assert ds[i]["sample_id"] == rows[i]["sample_id"] and ds[i]["actions_text"] == rows[i]["actions_text"]
    middle = rows[len(rows) // 2]["sample_id"]
    assert ds.lookup(middle)["sample_id"] == middle
    assert isinstance(ds[3]["rgb"], bytes) and all(isinstance(h, bytes) for h in ds[3]["history"])
    with pytest.raises(KeyError, match="no row with sample_id 'demo/none/0'"):
        ds.lookup("demo/none/0")
    with pytest.raises(IndexError):
        ds[len(ds)]


def test_images_decode_on_request(eco_cubemap):
    row = dataforge.open(eco_cubemap).get(3, decode_images=True)
    assert row["rgb"].shape == (36, 48, 3) and row["rgb"].dtype == np.uint8
    assert [face.shape for face in row["pano_rgb"]] == [(40, 40, 3)] * 4
    assert len(row["history"]) == len(row["history_steps"]) == 3


def test_sixteen_bit_depth_decodes_to_int32_millimetres():
    depth_mm = np.array([[0, 1250], [40000, 65535]], np.uint16)
    decoded = decode(encode_image(depth_mm, "png"))
    assert decoded.dtype == np.int32 and decoded.tolist() == depth_mm.astype(np.int32).tolist()


def test_the_reasoning_table_and_a_split_are_chosen_by_name(eco_cubemap, eco_waypoints):
    reasoning = dataforge.open(eco_cubemap, table="reasoning")
    assert len(reasoning) == reasoning.description.counts.reasoning and "frames" in reasoning[0]
    dataset_dir, _ = eco_waypoints
    splits = [row["split"] for row in steps_table(dataset_dir, ["split"])]
    val = dataforge.open(dataset_dir, split="val")
    assert len(val) == splits.count("val") and {val[i]["split"] for i in range(len(val))} == {"val"}
    with pytest.raises(InputError, match="no rows of split 'test' in steps; its splits are train, val$"):
        dataforge.open(dataset_dir, split="test")
    with pytest.raises(InputError, match="no table 'frames'"):
        dataforge.open(dataset_dir, table="frames")


def test_history_stored_as_references_reads_back_the_earlier_frames(eco_equirect):
    ds = dataforge.open(eco_equirect)
    row = ds[len(ds) - 1]
    assert row["history"] == [ds.lookup(f"{row['split']}/{row['episode_id']}/{s}")["rgb"]
                              for s in row["history_steps"]]
    assert len(row["history"]) == 4


def test_torch_batches_pad_history_with_a_mask(eco_cubemap):
    torch = pytest.importorskip("torch")
    from dataforge.torch_reader import TorchDataset

    data = TorchDataset(dataforge.open(eco_cubemap), columns=["rgb", "history", "step", "position",
                                                               "actions_text"])
    loader = torch.utils.data.DataLoader(data, batch_size=4, shuffle=False, num_workers=2,
                                         collate_fn=data.collate)
    batch = next(iter(loader))  # steps 0-3 of the first episode: 0, 1, 2 and 3 history frames
    assert batch["rgb"].shape == (4, 3, 36, 48) and batch["rgb"].dtype == torch.uint8
    assert batch["history"].shape == (4, 4, 3, 36, 48) and batch["history"].dtype == torch.uint8
    assert batch["history_mask"].tolist() == [[False] * 4, [True] + [False] * 3, [True] * 2 + [False] * 2,
                                              [True] * 3 + [False]]
    assert not batch["history"][0].any() and batch["history"][3, :3].any()
    assert batch["step"].tolist() == [0, 1, 2, 3] and batch["position"].shape == (4, 3)
    assert isinstance(batch["actions_text"], list) and len(batch["actions_text"]) == 4
    assert sum(len(b["step"]) for b in loader) == len(data)  # every row once, through forked workers


def test_dataforge_loader_is_a_dataloader_with_the_collate_its_history_needs(eco_cubemap):
    torch = pytest.importorskip("torch")

    loader = dataforge.loader(eco_cubemap, batch_size=4, columns=["rgb", "history", "step", "actions_text"])
    batch = next(iter(loader))
    assert isinstance(loader, torch.utils.data.DataLoader)
    assert batch["history"].shape == (4, 4, 3, 36, 48) and batch["history_mask"].sum(1).tolist() == [0, 1, 2, 3]
    assert batch["step"].tolist() == [0, 1, 2, 3] and len(batch["actions_text"]) == 4
    val = dataforge.loader(eco_cubemap, batch_size=100, split="demo", columns=["step"])
    assert sum(len(b["step"]) for b in val) == len(dataforge.open(eco_cubemap))


def test_fixed_history_items_batch_with_the_default_collate(eco_cubemap):
    torch = pytest.importorskip("torch")
    from dataforge.torch_reader import TorchDataset

    columns = ["rgb", "history", "step", "position", "actions_text"]
    fixed = TorchDataset(dataforge.open(eco_cubemap), columns=columns, fixed_history=True)
    item = fixed[2]
    assert item["history"].shape == (4, 3, 36, 48) and item["history_mask"].tolist() == [True, True, False, False]
    batch = next(iter(torch.utils.data.DataLoader(fixed, batch_size=4)))  # torch's default collate
    padded = TorchDataset(dataforge.open(eco_cubemap), columns=columns)
    expected = padded.collate([padded[i] for i in range(4)])
    assert batch.keys() == expected.keys()
    for key in ("rgb", "history", "history_mask", "step", "position"):
        assert torch.equal(batch[key], expected[key]), key
    assert batch["actions_text"] == expected["actions_text"]


def test_torch_collate_gives_depth_as_int32_or_float_metres():
    torch = pytest.importorskip("torch")
    from dataforge.torch_reader import HistoryCollate

    depth = decode([encode_image(np.full((2, 2), 1500, np.uint16), "png")] * 4)
    rows = [{"history": [], "pano_depth_mm": depth}]
    assert HistoryCollate(2, (2, 2, 3))(rows)["pano_depth_mm"].dtype == torch.int32
    metres = HistoryCollate(2, (2, 2, 3), depth_unit="m")(rows)["pano_depth_mm"]
    assert metres.dtype == torch.float32 and metres.shape == (1, 4, 2, 2)
    assert float(metres[0, 0, 0, 0]) == pytest.approx(1.5)
