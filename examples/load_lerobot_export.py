"""Load a `dataforge export DIR --to lerobot OUT` folder with LeRobot's own reader:

    dataforge export build/demo --to lerobot /tmp/demo_lerobot
    python examples/load_lerobot_export.py /tmp/demo_lerobot       # needs `pip install lerobot`

Prints the dataset's size, the first frame's features, and a sample with history (two frames back) and the
next actions (LeRobot's ``delta_timestamps`` in seconds: ``fps`` is 1 unless exported with ``--fps``, so one
second is one step). ``action`` is the action id; ``dataset.features["action"]["labels"]`` names each id.
"""
import sys

from lerobot.datasets.lerobot_dataset import LeRobotDataset


def main(root: str) -> None:
    dataset = LeRobotDataset("dataforge/export", root=root)
    print(f"{len(dataset)} frames, {dataset.num_episodes} episodes, fps {dataset.fps}")
    first = dataset[0]
    for key, value in first.items():
        print(f"  {key}: {tuple(value.shape)} {value.dtype}" if hasattr(value, "shape") else f"  {key}: {value!r}")
    step = 1.0 / dataset.fps
    windows = LeRobotDataset("dataforge/export", root=root, delta_timestamps={
        "observation.images.rgb": [-2 * step, -step, 0.0], "action": [0.0, step, 2 * step]})
    sample = windows[1]
    names = dataset.features["action"]["labels"]
    print(f"frame 1: images {tuple(sample['observation.images.rgb'].shape)}, padded "
          f"{sample['observation.images.rgb_is_pad'].tolist()}; next actions "
          f"{[names[int(a)] for a in sample['action'].reshape(-1).tolist()]}")


if __name__ == "__main__":
    main(sys.argv[1])
