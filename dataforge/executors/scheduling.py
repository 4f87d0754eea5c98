"""What every executor shares: the order in which shards are taken, and the one progress bar of samples."""
from __future__ import annotations

from collections import Counter

from .. import progress


def progress_bar(total: int, enabled: bool):
    """The build's bar of samples on stderr; shown only when ``enabled`` and stderr is a terminal."""
    return progress.progress_bar("build", "sample", total, enabled)


def work_order(plans: list) -> list:
    """The order in which workers take shards: scene by scene, the scene with the most steps first, and within
    a scene the largest shard first (shard files are named by the plan, so the order changes no output).

    Consecutive shards share their scene, so a worker loads each scene (seconds for a textured MP3D mesh)
    about once, not once per shard; and the last shards to start are small ones, so no worker idles long at
    the end.
    """
    scene_steps = Counter()
    for plan in plans:
        scene_steps[plan.scene_id] += plan.num_steps
    return sorted(plans, key=lambda plan: (-scene_steps[plan.scene_id], plan.scene_id, -plan.num_steps,
                                           plan.index))
