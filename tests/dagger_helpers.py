"""Policies of the closed-loop tests, named in recipes as ``dagger_helpers:<factory>`` (tests/ is on the path
of the test process, and of a subprocess given it in PYTHONPATH)."""
import threading

from dataforge.actions import STOP

RELEASE = threading.Event()  # what the hanging policy waits for; the test sets it once the build has failed
CALLS: list[list[str]] = []  # episode ids of each act() call of ``recording``


class _Policy:
    observes = frozenset()

    def reset(self, episode):
        pass


class StopAtOnce(_Policy):
    def act(self, observations):
        return [STOP for _ in observations]


class Raising(_Policy):
    def act(self, observations):
        raise RuntimeError("the model ran out of memory")


class Hanging(_Policy):
    def act(self, observations):
        RELEASE.wait()
        return [STOP for _ in observations]


class UnknownAction(_Policy):
    def act(self, observations):
        return [7 for _ in observations]


class Recording(_Policy):
    """Looks at the RGB frame (so the loop renders it) and goes forward three primitives at a time."""

    observes = frozenset({"rgb"})

    def act(self, observations):
        CALLS.append([(o.episode_id, o.rgb.shape, str(o.rgb.dtype)) for o in observations])
        return [[1, 1, 1] for _ in observations]


def stop_at_once(worker_index, device):
    return StopAtOnce()


def raising(worker_index, device):
    return Raising()


def hanging(worker_index, device):
    return Hanging()


def unknown_action(worker_index, device):
    return UnknownAction()


def recording(worker_index, device):
    return Recording()


class Spinning(_Policy):
    def act(self, observations):
        return [2 for _ in observations]  # LEFT, forever


def spinning(worker_index, device):
    return Spinning()


def logged(worker_index, device):
    """StopAtOnce, after appending "<worker_index> <device>" to the file named by $DAGGER_FACTORY_LOG."""
    import os
    with open(os.environ["DAGGER_FACTORY_LOG"], "a") as log:
        log.write(f"{worker_index} {device}\n")
    return StopAtOnce()


class Seeing(_Policy):
    """Observes RGB, depth and the frames so far, records what it got, goes forward."""

    observes = frozenset({"rgb", "depth", "frames"})

    def act(self, observations):
        CALLS.append([(o.episode_id, o.step, len(o.frames), o.depth.shape, str(o.depth.dtype),
                       float(o.depth.max()), o.instruction, o.rgb.shape) for o in observations])
        return [1 for _ in observations]


def seeing(worker_index, device):
    return Seeing()


class Tokens(_Policy):
    """Records each observation's (episode id, instruction tokens), stops."""

    def act(self, observations):
        CALLS.append([(o.episode_id, o.instruction_tokens) for o in observations])
        return [STOP for _ in observations]


def tokens(worker_index, device):
    return Tokens()


class WithoutAct:
    def reset(self, episode):
        pass


def without_act(worker_index, device):
    return WithoutAct()


def tensor_actions(worker_index, device):
    """A policy answering as a PyTorch model's argmax does: a tensor of action ids (FORWARD, then STOP)."""
    import torch

    class TensorPolicy(_Policy):
        def act(self, observations):
            return torch.tensor([1 if o.step < 4 else STOP for o in observations])

    return TensorPolicy()


def write_rxr_guide(episodes_dir, content, ground_truth):
    """``content`` and ``ground_truth`` (an R2R-CE split, ``build_helpers.demo_split``) written as RxR-CE's
    demo/demo_guide{,_gt}.json.gz beside it, each instruction with RxR-CE's fields and string tokens."""
    import gzip
    import json

    records = [{**r, "instruction": {"instruction_id": str(r["episode_id"]), "language": "en-US", "annotator_id": "a",
                                     "instruction_text": r["instruction"]["instruction_text"],
                                     "instruction_tokens": [str(t) for t in r["instruction"]["instruction_tokens"]]}}
               for r in content["episodes"]]
    for name, value in (("demo_guide.json.gz", {"episodes": records}), ("demo_guide_gt.json.gz", ground_truth)):
        (episodes_dir / "demo" / name).write_bytes(gzip.compress(json.dumps(value).encode()))


class FirstStops(_Policy):
    """STOP at once in episode 1, the expert's action in the others."""

    def act(self, observations):
        return [STOP if o.episode_id == "1" else o.expert_action for o in observations]


def first_stops(worker_index, device):
    return FirstStops()
