"""DAgger with a tiny PyTorch policy, on the CPU, in the demo house: train on the expert's data, let the
policy drive with the expert mixed in (beta = p^round), aggregate the expert-labelled poses it reached,
retrain, and print the closed-loop metrics of each round.

    python examples/dagger_loop.py --out /tmp/dagger_demo              # needs torch (the CPU wheel is enough)
    python examples/dagger_loop.py --out /tmp/dagger_demo --episodes 8 --rounds 3 --epochs 20

Each round is a ``dataforge`` build: round 0 the expert's own episodes (a plain build), round r >= 1 the
rollouts of the policy trained so far (``dagger.policy``, ``dagger.round: r``); every build writes one step row
per pose (``step_rows: primitive``) labelled with the expert's next primitive action (``labels: expert``), and
the rollouts' metrics (success, SPL, nDTW, ...) to table ``rollouts``. The policy is registered in this process
(``register_policy``), so the builds run here with one worker.
"""
from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from PIL import Image

from dataforge.builder import build
from dataforge.policies import register_policy
from dataforge.recipe import recipe_from_dict

ACTIONS = {"stop": 0, "forward": 1, "left": 2, "right": 3}
SIZE = 32  # camera pixels a side


class TinyPolicy(torch.nn.Module):
    """RGB (3, SIZE, SIZE) -> scores of STOP, FORWARD, LEFT, RIGHT."""

    def __init__(self):
        super().__init__()
        self.layers = torch.nn.Sequential(
            torch.nn.Conv2d(3, 16, 5, stride=2, padding=2), torch.nn.ReLU(),
            torch.nn.Conv2d(16, 32, 3, stride=2, padding=1), torch.nn.ReLU(),
            torch.nn.AdaptiveAvgPool2d(4), torch.nn.Flatten(), torch.nn.Linear(32 * 16, 4))

    def forward(self, rgb: torch.Tensor) -> torch.Tensor:
        return self.layers(rgb.float() / 255.0)


class DrivingPolicy:
    """The dataforge policy around a trained ``TinyPolicy``: one batched forward per ``act`` call."""

    observes = {"rgb"}

    def __init__(self, model: TinyPolicy, device: str):
        self.model, self.device = model.to(device).eval(), device

    def reset(self, episode) -> None:
        pass

    def act(self, observations) -> list[int]:
        rgb = torch.from_numpy(np.stack([o.rgb for o in observations])).permute(0, 3, 1, 2).to(self.device)
        with torch.no_grad():
            return self.model(rgb).argmax(dim=1).tolist()


def recipe(out: Path, episodes: int, **dagger):
    """The demo house at SIZE px, a row per pose labelled with the next primitive, no panorama."""
    return recipe_from_dict({
        "name": out.name, "inputs": {"format": "synthetic", "synthetic": {"episodes": episodes}},
        "camera": {"width": SIZE, "height": SIZE}, "panorama": {"enabled": False}, "tasks": ["action"],
        "history": {"frames": 0}, "step_rows": "primitive", "future_actions": 1, "actions": {"max_merge": 1},
        "output": {"dir": str(out)}, "progress": False,
        **({"dagger": {"max_steps": 150, "takeover_steps": 8, "intervene_after": 6, **dagger}} if dagger else {}),
    }, out.parent)


def samples(dataset_dir: Path) -> tuple[torch.Tensor, torch.Tensor]:
    """The (N, 3, SIZE, SIZE) uint8 frames and (N,) expert action ids of a build's step rows."""
    table = pq.read_table(dataset_dir / "data" / "steps", columns=["rgb", "actions"]).to_pylist()
    rgb = np.stack([np.asarray(Image.open(io.BytesIO(row["rgb"]["bytes"])).convert("RGB")) for row in table])
    labels = [ACTIONS[row["actions"][0]["kind"]] for row in table]
    return torch.from_numpy(rgb).permute(0, 3, 1, 2).contiguous(), torch.tensor(labels)


def train(model: TinyPolicy, frames: torch.Tensor, labels: torch.Tensor, epochs: int, seed: int) -> float:
    """Fit ``model`` to the aggregated data; returns the last epoch's mean loss."""
    generator = torch.Generator().manual_seed(seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=3e-3)
    weights = 1.0 / torch.bincount(labels, minlength=4).clamp(min=1).float()  # STOP is rare: balance the classes
    loss_of = torch.nn.CrossEntropyLoss(weight=weights / weights.sum() * 4)
    model.train()
    for _ in range(epochs):
        order, total = torch.randperm(len(labels), generator=generator), 0.0
        for batch in order.split(64):
            optimiser.zero_grad()
            loss = loss_of(model(frames[batch]), labels[batch])
            loss.backward()
            optimiser.step()
            total += loss.item() * len(batch)
    return total / len(labels)


def main(argv=None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=Path, required=True, help="folder for the builds of every round")
    parser.add_argument("--episodes", type=int, default=6)
    parser.add_argument("--rounds", type=int, default=2, help="DAgger rounds after the expert's data")
    parser.add_argument("--epochs", type=int, default=15)
    parser.add_argument("--p", type=float, default=0.5, help="beta = p^round")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    torch.use_deterministic_algorithms(True)
    model = TinyPolicy()
    register_policy("tiny_cnn", lambda worker_index, device: DrivingPolicy(model, device))

    expert = build(recipe(args.out / "round0_expert", args.episodes), overwrite=True, progress=False)
    frames, labels = samples(expert.out_dir)
    print(f"round 0: {len(labels)} expert samples from {expert.episodes} episodes")
    results = []
    for round_index in range(1, args.rounds + 1):
        loss = train(model, frames, labels, args.epochs, seed=round_index)
        rolled = build(recipe(args.out / f"round{round_index}", args.episodes, policy="tiny_cnn",
                              round=round_index, p=args.p), overwrite=True, progress=False)
        metrics = rolled.dagger
        results.append(metrics)
        print(f"round {round_index}: trained on {len(labels)} samples (loss {loss:.3f}); beta "
              f"{args.p ** round_index:.3f}; {metrics['rollouts']} rollouts: success {metrics['success']:.2f}, "
              f"spl {metrics['spl']:.2f}, ndtw {metrics['ndtw']:.2f}, distance_to_goal "
              f"{metrics['distance_to_goal']:.2f} m, interventions {metrics['interventions']:.2f}, policy steps "
              f"{metrics['policy_steps']:.1f} of {metrics['steps']:.1f}")
        more_frames, more_labels = samples(rolled.out_dir)  # every pose reached, labelled by the expert
        frames, labels = torch.cat([frames, more_frames]), torch.cat([labels, more_labels])
    return results


if __name__ == "__main__":
    main()
