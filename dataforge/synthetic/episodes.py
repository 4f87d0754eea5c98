"""R2R-CE episode files for the demo house: ``{split}/{split}.json.gz`` and ``{split}/{split}_gt.json.gz``.

The layout matches VLN-CE's R2R_VLNCE_v1-3 files: top-level ``episodes`` and ``instruction_vocab``; each
episode has episode_id (int), trajectory_id, scene_id (relative to a scenes root), start_position (3,),
start_rotation [x, y, z, w] (pure yaw), info.geodesic_distance, goals [{position, radius}], instruction
{instruction_text, instruction_tokens} and reference_path; the ground truth maps str(episode_id) to
locations ([start] + the position after each FORWARD), actions and forward_steps.
"""
from __future__ import annotations

import gzip
import json
import re
from pathlib import Path

import numpy as np

from ..actions import FORWARD
from ..geometry import yaw_to_quaternion
from .instructions import describe_route
from .layout import House
from .routes import Route

GOAL_RADIUS = 3.0
SPECIAL_WORDS = ("<pad>", "<unk>")


def episode_records(house: House, routes: list[Route], scene_id: str) -> tuple[dict, dict]:
    """The contents of the episode file and of the ground-truth file for ``routes``, episode ids from 1."""
    rng = np.random.default_rng([house.seed, 2])
    episodes, ground_truth = [], {}
    for episode_id, route in enumerate(routes, start=1):
        episodes.append({
            "episode_id": episode_id,
            "trajectory_id": episode_id,
            "scene_id": scene_id,
            "start_position": route.start.tolist(),
            "start_rotation": yaw_to_quaternion(route.start_yaw).tolist(),
            "info": {"geodesic_distance": route.length},
            "goals": [{"position": route.waypoints[-1].tolist(), "radius": GOAL_RADIUS}],
            "instruction": {"instruction_text": describe_route(house, route, rng), "instruction_tokens": []},
            "reference_path": route.reference_path.tolist(),
        })
        ground_truth[str(episode_id)] = {
            "locations": route.locations.tolist(),
            "actions": list(route.actions),
            "forward_steps": route.actions.count(FORWARD),
        }
    texts = [e["instruction"]["instruction_text"] for e in episodes]
    return {"episodes": episodes, "instruction_vocab": instruction_vocab(texts)}, ground_truth


def instruction_vocab(texts: list[str]) -> dict:
    """An R2R-CE ``instruction_vocab`` (word_list, word2idx_dict, stoi, itos, num_vocab, UNK/PAD index)
    of the lower-cased words and punctuation in ``texts``, sorted after "<pad>" and "<unk>"."""
    words = list(SPECIAL_WORDS) + sorted({w for t in texts for w in re.findall(r"\w+|[^\w\s]", t.lower())})
    index = {word: i for i, word in enumerate(words)}
    return {"word_list": words, "word2idx_dict": index, "stoi": index, "itos": words, "num_vocab": len(words),
            "UNK_INDEX": 1, "PAD_INDEX": 0}


def write_gzip_json(path: Path, content) -> Path:
    """Write ``content`` as gzip-compressed JSON with a zero timestamp, so equal content gives equal bytes."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(gzip.compress(json.dumps(content).encode("utf-8"), mtime=0))
    return path
