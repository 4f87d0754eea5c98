"""From an episode's step samples and a renderer to Parquet rows.

Each pose is rendered and encoded once, keyed by its frame (``steps`` module docstring): a sample's history
frames are earlier frames' encoded monocular images, its next-step panorama is the panorama at its
``next_frame`` (the stop's is its own: the agent does not move), and the monocular frame is the front cubemap
face when the camera equals a face. A build that renders every frame (``recipe.renders_frames``) renders the
panorama only where a row needs it, the monocular frame elsewhere.
"""
from __future__ import annotations

import json
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np
import pyarrow as pa

from . import depth as depth_codec
from . import panorama
from .errors import InputError
from .geometry import Camera, sensor_view
from .images import encode_image
from .prompts import (REASONING_TASK, STEP_TASKS, answer, conversation, conversation_column, image_answer,
                      reasoning_prompt, step_prompts, step_variants)
from .shards import Feature, image, images, structs, value, values
from .steps import StepSample, frame_step_indices, step_samples
from .history import reasoning_indices

LABEL_FIELDS = [("kind", pa.string()), ("amount", pa.float64()), ("unit", pa.string()), ("text", pa.string())]
PROMPT_FIELDS = [("task", pa.string()), ("with_instruction", pa.bool_()), ("text", pa.string())]
MESSAGE_FIELDS = [("from", pa.string()), ("value", pa.string())]
TIMED_WORD_FIELDS = [("word", pa.string()), ("start_time", pa.float64()), ("end_time", pa.float64())]

# Episode fields that ``inputs.extra_columns`` carries into every row of both tables (null where an episode
# lacks one): VLN-CE's RxR instruction fields (habitat_extensions/task.py, ExtendedInstructionData), the
# annotation role it read the episode under, and R2R-CE's tokens and geodesic distance.
EXTRA_FEATURES = {feature.name: feature for feature in (
    value("role", pa.string(), "annotation role the instruction was read under (RxR-CE): guide or follower"),
    value("language", pa.string(), "language of the instruction (RxR-CE: en-US, en-IN, hi-IN, te-IN)"),
    value("instruction_id", pa.string(), "id of the instruction in its dataset (RxR-CE)"),
    value("annotator_id", pa.string(), "id of the annotator who wrote or spoke the instruction (RxR-CE)"),
    value("edit_distance", pa.float64(), "the annotation's edit_distance as RxR-CE gives it; null when absent"),
    structs("timed_instruction", TIMED_WORD_FIELDS, "the instruction's words with the start and end time in "
                                                    "seconds of each in the annotator's speech (RxR-CE)"),
    values("instruction_tokens", pa.int64(), "the instruction as token ids into the split's vocabulary "
                                             "(VLN-CE instruction_tokens)"),
    value("geodesic_distance", pa.float64(), "geodesic distance from the start to the goal in metres "
                                             "(VLN-CE info.geodesic_distance)"),
    value("scene_id_as_written", pa.string(), "the scene id as the episode file wrote it (scene_id is the "
                                              "canonical one: the scene file's path below inputs.scenes_root)"),
)}
# RxR-CE's instruction_tokens are strings (VLN-CE's ExtendedInstructionData: Optional[List[str]]), R2R-CE's ids.
RXR_TOKENS = values("instruction_tokens", pa.string(), "the instruction's tokens (RxR-CE instruction_tokens, "
                                                       "strings as VLN-CE reads them)")


def extra_features(columns, reader_format: str | None = None) -> list[Feature]:
    """The features of the extra ``columns`` of a build reading ``reader_format`` episodes (``inputs.format``)."""
    return [RXR_TOKENS if name == RXR_TOKENS.name and reader_format == "rxr_ce" else EXTRA_FEATURES[name]
            for name in columns]


@dataclass
class Timings:
    """Seconds spent per stage, summed over a build."""

    seconds: dict[str, float] = field(default_factory=lambda: {"render": 0.0, "encode": 0.0, "write": 0.0})

    @contextmanager
    def stage(self, name: str):
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    def add(self, other: "Timings") -> None:
        for name, secs in other.seconds.items():
            self.seconds[name] = self.seconds.get(name, 0.0) + secs


# The columns that name an episode, and a pose's, in every table.
EPISODE_FEATURES = (
    value("split", pa.string(), "dataset split of the episode"),
    value("scene_id", pa.string(), "the scene's mesh file below inputs.scenes_root, one id per scene however "
                                    "the episode file spells it (bare HM3D ids, a data/scene_datasets/ prefix)"),
    value("episode_id", pa.string(), "episode id"),
    value("trajectory_id", pa.string(), "trajectory id (episodes of one path share it)"),
    value("instruction", pa.string(), "the navigation instruction"),
)
POSITION = values("position", pa.float64(), "agent base position [x, y, z] in metres, Habitat frame (Y up)")
ROTATION = values("rotation", pa.float64(), "heading as a quaternion [x, y, z, w]")


def _id_features(recipe) -> list[Feature]:
    return [
        value("sample_id", pa.string(), "unique id: <split>/<episode_id>/<step> (steps; f<frame_index> for rows "
                                        "at every frame) or <split>/<episode_id>"),
        value("source", pa.string(), "where the trajectory comes from: oracle (reference), recovery or "
                                    "dagger (a closed-loop rollout)"),
        *EPISODE_FEATURES,
        value("num_steps", pa.int32(), "number of merged steps in the episode, the final stop included"),
    ] + extra_features(recipe.inputs.extra_columns, recipe.inputs.format)


def step_features(recipe) -> list[Feature]:
    """The columns of a per-step row, declared once for the schema, meta/info.json and the dataset card."""
    features = _id_features(recipe) + [
        value("step", pa.int32(), "index of this merged step in the episode, from 0" if recipe.step_rows == "merged"
              else "index of the merged step this pose belongs to, from 0"),
    ]
    if recipe.step_rows == "primitive":
        features += [
            value("frame_index", pa.int32(), "index of this pose among the episode's frames (the primitive actions "
                                             "taken before it; frame_index in table frames); 0 = the start pose"),
            value("at_merged_step", pa.bool_(), "whether a merged step starts at this pose"),
        ]
    features += [
        POSITION,
        value("yaw", pa.float64(), "heading in radians about +Y; 0 looks along -Z, a left turn is +yaw"),
        ROTATION,
    ]
    if recipe.actions.tilt_step_deg is not None:
        features.append(value("pitch", pa.float64(), "sensor pitch in radians from the agent's looks, positive "
                                                     "up, 0 = level; the monocular camera is mounted "
                                                     "camera.pitch_deg above it, the panorama stays level"))
    features += [
        image("rgb", "current monocular RGB frame"),
        images("history", "history frames, oldest first (empty when history.storage is reference)"),
        history_index_feature(recipe),
    ] + panorama_features(recipe) + [
        structs("actions", LABEL_FIELDS, "the next K merged actions: kind (forward/left/right/look_up/"
                                         "look_down/stop), amount, unit (cm/degrees/null), text"),
        value("actions_text", pa.string(), "the next K merged actions in words, comma separated"),
        structs("prompts", PROMPT_FIELDS, "one prompt per enabled task and instruction variant"),
    ] + conversation_features(recipe)
    return features


def conversation_features(recipe, tasks=None) -> list[Feature]:
    """The conversation columns (``prompts.conversations``), one per enabled task and variant among
    ``tasks`` (default: the per-step ones), each a list of {from, value} in the LLaVA form."""
    if not recipe.prompts.conversations:
        return []
    variants = step_variants(recipe.tasks, recipe.prompts.with_instruction) if tasks is None else \
        [(name, True) for name in tasks if name in recipe.tasks]
    return [structs(conversation_column(name, flag), MESSAGE_FIELDS,
                    f"task {name} {'with' if flag else 'without'} the instruction as a LLaVA conversation: "
                    "[{from: human, value: prompt}, {from: gpt, value: answer}]; each <image> token stands "
                    "for an image of the task's input columns (then of its target column in the answer), in "
                    "order")
            for name, flag in variants]


def _index_feature(recipe, of_steps: tuple[str, str], of_frames: tuple[str, str]) -> Feature:
    """An int32 list column of indices into merged steps or into frames (``history.source``): its
    ``(name, description)`` of each."""
    name, description = of_frames if recipe.history.source == "primitive" else of_steps
    return values(name, pa.int32(), description)


def history_index_feature(recipe) -> Feature:
    """The column of the history frames' indices: merged steps, or frames."""
    return _index_feature(recipe, ("history_steps", "step indices (within the episode) of the history frames"),
                          ("history_frames", "frame indices (frame_index in table frames) of the history frames: "
                                             "N spread uniformly over all the frames before this pose, one after "
                                             "every primitive action"))


def reasoning_index_feature(recipe) -> Feature:
    """The column of the reasoning frames' indices: merged steps, or frames."""
    return _index_feature(recipe, ("frame_steps", "step indices of the frames"),
                          ("frame_indices", "frame indices (frame_index in table frames) of the frames: N spread "
                                            "uniformly over every frame of the path, one after every primitive "
                                            "action"))


def episode_values(episode) -> dict:
    """The values of ``EPISODE_FEATURES`` for ``episode``'s rows."""
    return {"split": episode.split, "scene_id": episode.scene_id, "episode_id": str(episode.episode_id),
            "trajectory_id": str(episode.trajectory_id), "instruction": episode.instruction}


def frame_features(recipe) -> list[Feature]:
    """The columns of table frames: one row per frame (the pose after every primitive action), in order."""
    return [
        value("sample_id", pa.string(), "unique id: <split>/<episode_id>/f<frame_index>"),
        *EPISODE_FEATURES,
        value("frame_index", pa.int32(), "index of the frame in the episode: the primitive actions taken before "
                                         "it; 0 = the start pose; the final stop makes no frame"),
        value("action", pa.int32(), "the primitive action that led to this frame (STOP=0 FORWARD=1 LEFT=2 "
                                    "RIGHT=3 LOOK_UP=4 LOOK_DOWN=5); -1 for frame 0"),
        value("step", pa.int32(), "the merged step this frame belongs to (its pose is where that step's "
                                  "primitives are being taken)"),
        POSITION,
        ROTATION,
        image("rgb", "monocular RGB frame at this pose (as steps.rgb)"),
    ] + ([image("depth_mm", "monocular depth at this pose: z-depth, 16-bit PNG, millimetres, 0 = no hit "
                            "(depth.raw_mm)")] if recipe.depth.raw_mm else [])


def panorama_features(recipe) -> list[Feature]:
    """The step columns that hold one image per panorama face (per equirect), in the face order; none when
    the recipe has no panorama."""
    if not recipe.panorama.enabled:
        return []
    faces = panorama.FACE_NAMES
    pano = f"{len(faces)} cubemap faces: {', '.join(faces)}" if recipe.panorama.format == "cubemap" \
        else "1 equirectangular image (2:1, centre column = heading)"
    features = [
        images("pano_rgb", f"RGB panorama at this step: {pano}"),
        images("pano_depth", f"colormapped depth panorama at this step (see depth in meta/info.json): {pano}"),
        images("next_pano_rgb", "RGB panorama at the next step (the stop step repeats its own)"),
        images("next_pano_depth", "colormapped depth panorama at the next step"),
    ]
    if recipe.depth.raw_mm:
        features += [images("pano_depth_mm", "lossless depth panorama, 16-bit PNG, millimetres, 0 = no hit"),
                     images("next_pano_depth_mm", "lossless depth panorama at the next step")]
    return features


def reasoning_features(recipe) -> list[Feature]:
    """The columns of a per-episode instruction-reasoning row."""
    return _id_features(recipe) + [
        images("frames", "N frames sampled uniformly over the whole path"),
        reasoning_index_feature(recipe),
        value("prompt", pa.string(), "the instruction-reasoning prompt; its target is `instruction`"),
    ] + conversation_features(recipe, [REASONING_TASK.name])


@dataclass
class RenderedPose:
    """What one pose looks like: ``rgb`` (H, W, 3) uint8 monocular frame and ``depth`` (H, W) float32 its
    z-depth in metres, ``pano_rgb`` (F, h, w, 3) uint8 and ``pano_depth`` (F, h, w) float32 metres (faces:
    z-depth; equirect: range), F = 4 faces or 1 equirect."""

    rgb: np.ndarray
    pano_rgb: np.ndarray
    pano_depth: np.ndarray
    rgb_is_face: int | None = None  # the pano face that ``rgb`` is, so it is encoded once
    depth: np.ndarray | None = None


@dataclass
class EncodedPose:
    """Encoded images of one pose, as image column values ``{"bytes", "path"}``."""

    rgb: dict
    pano_rgb: list[dict]
    pano_depth: list[dict]
    pano_depth_mm: list[dict]
    depth_mm: dict | None = None  # the monocular depth, where table frames keeps it (depth.raw_mm)

    @property
    def nbytes(self) -> int:
        mono_depth = [self.depth_mm] if self.depth_mm is not None else []
        return sum(len(img["bytes"]) for img in [self.rgb, *mono_depth, *self.pano_rgb, *self.pano_depth,
                                                 *self.pano_depth_mm])


def render_key(recipe) -> str:
    """Recipes with the same key cast the same rays for the same poses and can share renders."""
    d = recipe.to_dict()
    # the poses rendered, and which get a panorama, follow the rows' and the history's granularity
    return json.dumps({k: d[k] for k in ("inputs", "actions", "renderer", "camera", "recovery", "dagger",
                                         "step_rows")} |
                      {"panorama": {k: d["panorama"][k] for k in ("enabled", "format", "face_size",
                                                                 "equirect_height")},
                       "renders_frames": recipe.renders_frames},
                      sort_keys=True)


class PoseRenderer:
    """Renders the monocular view and the panorama of poses with one renderer and a recipe's view settings."""

    def __init__(self, recipe, renderer, timings: Timings):
        self.renderer = renderer
        self.timings = timings
        cam, self.pano = recipe.camera, recipe.panorama
        self.camera = Camera(cam.width, cam.height, cam.hfov_deg)
        self.sensor_height = cam.sensor_height_m
        self.mount_pitch = math.radians(cam.pitch_deg)
        self.mono_is_front_face = (self.pano.enabled and self.pano.format == "cubemap"
                                   and self.camera == Camera(self.pano.face_size, self.pano.face_size, 90.0))

    def render(self, poses, with_panorama: bool = True) -> list[RenderedPose]:
        """The rendered ``poses``; ``with_panorama=False`` renders the monocular frame alone."""
        with self.timings.stage("render"):
            if not (self.pano.enabled and with_panorama):
                panos = [(np.empty((0, 1, 1, 3), np.uint8), np.empty((0, 1, 1), np.float32))] * len(poses)
            elif self.pano.format == "cubemap":
                panos = panorama.render_cubemaps(self.renderer, poses, self.pano.face_size, self.sensor_height)
            else:
                h = self.pano.equirect_height
                panos = [tuple(a[None] for a in pano)
                         for pano in panorama.render_equirects(self.renderer, poses, h, 2 * h, self.sensor_height)]
            front = panorama.FACE_NAMES.index("front")
            # the level front face is the monocular frame of a pose whose camera is level too
            shares_face = with_panorama and self.mono_is_front_face
            faces = [front if shares_face and pose.pitch + self.mount_pitch == 0.0 else None for pose in poses]
            views = [sensor_view(pose, self.camera, self.sensor_height, self.mount_pitch)
                     for pose, face in zip(poses, faces) if face is None]
            frames, depths = (iter(images) for images in (self.renderer.render(views) if views else ((), ())))
            mono = [(rgb[face], depth[face]) if face is not None else (next(frames), next(depths))
                    for (rgb, depth), face in zip(panos, faces)]
        return [RenderedPose(m, rgb, depth, face, m_depth)
                for (m, m_depth), (rgb, depth), face in zip(mono, panos, faces)]


class PoseEncoder:
    """Encodes rendered poses with a recipe's image and depth-encoding settings.

    ``encode(rendered, shared)`` looks each group of images up in ``shared`` (a dict the caller keeps per
    batch of rendered poses) by the settings that produce it, so ablation variants that differ only in depth
    encoding encode their RGB images once.
    """

    def __init__(self, recipe, timings: Timings):
        self.images = recipe.images
        self.raw_mm = recipe.depth.raw_mm
        self.mono_mm = recipe.depth.raw_mm and recipe.writes_frames_table
        self.encoding = depth_encoding(recipe)
        self.timings = timings

    def encode(self, rendered: list[RenderedPose], shared: dict | None = None) -> list[EncodedPose]:
        shared = {} if shared is None else shared
        img = self.images
        with self.timings.stage("encode"):
            rgb = self._shared(shared, ("rgb", img.codec, img.quality), self._encode_rgb, rendered)
            depth = self._shared(shared, ("depth", repr(self.encoding), img.depth_codec, img.quality),
                                 self._encode_depth, rendered)
            raw = self._shared(shared, ("mm",), self._encode_mm, rendered) if self.raw_mm \
                else [[] for _ in rendered]
            mono_mm = self._shared(shared, ("mono mm",), self._encode_mono_mm, rendered) if self.mono_mm \
                else [None] * len(rendered)
        return [EncodedPose(mono, faces, d, mm, m) for (mono, faces), d, mm, m in zip(rgb, depth, raw, mono_mm)]

    @staticmethod
    def _shared(shared: dict, key: tuple, encode_one, rendered: list[RenderedPose]) -> list:
        if key not in shared:
            shared[key] = list(encoding_pool().map(encode_one, rendered)) if len(rendered) > 1 \
                else [encode_one(r) for r in rendered]
        return shared[key]

    def _encode_rgb(self, r: RenderedPose) -> tuple[dict, list[dict]]:
        codec = self.images.codec
        faces = [self._image(face, codec) for face in r.pano_rgb]
        return (self._image(r.rgb, codec) if r.rgb_is_face is None else faces[r.rgb_is_face]), faces

    def _encode_depth(self, r: RenderedPose) -> list[dict]:
        return [self._image(depth_codec.encode_rgb(d, self.encoding), self.images.depth_codec)
                for d in r.pano_depth]

    def _encode_mm(self, r: RenderedPose) -> list[dict]:
        return [self._image(depth_codec.encode_mm(d), "png") for d in r.pano_depth]

    def _encode_mono_mm(self, r: RenderedPose) -> dict:
        return self._image(depth_codec.encode_mm(r.depth), "png")

    def _image(self, pixels: np.ndarray, codec: str) -> dict:
        quality = None if codec == "png" else self.images.quality
        return _image_value(encode_image(pixels, codec, quality))


# Threads per process that encode a batch's poses in parallel: cv2.imencode and numpy release the GIL, so a
# worker whose renderer is fast (a GPU) is not held up by its JPEG / PNG encoding. Results keep the poses'
# order, so the bytes do not depend on the count.
ENCODE_THREADS = min(16, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
_pool: dict = {}


def encoding_pool() -> ThreadPoolExecutor:
    """This process's encoding threads (a forked child makes its own: threads do not survive a fork)."""
    if _pool.get("pid") != os.getpid():
        _pool.update(pid=os.getpid(), pool=ThreadPoolExecutor(ENCODE_THREADS, thread_name_prefix="encode"))
    return _pool["pool"]


def _image_value(data: bytes) -> dict:
    return {"bytes": data, "path": None}


def depth_encoding(recipe) -> depth_codec.DepthEncoding:
    return depth_codec.DepthEncoding.from_config(recipe.depth)


def episode_steps(episode, recipe):
    """The merged step samples of ``episode`` under ``recipe``'s action, history and label settings."""
    return step_samples(episode, action_space=recipe.actions, future_actions=recipe.future_actions,
                        history_frames=recipe.history.frames, history_policy=recipe.history.policy,
                        rows=recipe.step_rows, history_source=recipe.history.source)


def panorama_frames(steps: list[StepSample]) -> list[int]:
    """The frames whose panorama a row shows: each row's own and its next frame, in order."""
    return sorted({frame for step in steps for frame in (step.frame, step.next_frame)})


def episode_rows(episode, recipe, steps: list[StepSample], encoded: dict[int, EncodedPose]) \
        -> tuple[list[tuple[dict, int]], tuple[dict, int]]:
    """Rows of one episode from its step samples and their encoded poses by frame (the rows' frames and next
    frames with their panorama, and the history frames): ``[(step_row, image_bytes)]`` and
    ``(reasoning_row, image_bytes)``."""
    ids = {"source": episode.source, **episode_values(episode), "num_steps": steps[0].num_steps,
           **extra_values(episode, recipe.inputs.extra_columns, recipe.inputs.format)}
    embed_history = recipe.history.storage == "embed"
    step_frames = [step.frame for step in steps if step.at_merged_step]
    history_frame = (lambda i: i) if recipe.history.source == "primitive" else step_frames.__getitem__
    history_column = history_index_feature(recipe).name
    primitive_rows = recipe.step_rows == "primitive"
    rows = []
    for step in steps:
        now, nxt = encoded[step.frame], encoded[step.next_frame]
        history = [encoded[history_frame(i)].rgb for i in step.history] if embed_history else []
        labels = [label.to_dict() for label in step.labels]
        row = {
            **ids, "sample_id": f"{episode.split}/{episode.episode_id}/" + (f"f{step.frame}" if primitive_rows
                                                                             else str(step.step)),
            "step": step.step,
            **({"frame_index": step.frame, "at_merged_step": step.at_merged_step} if primitive_rows else {}),
            "position": step.pose.position.tolist(), "yaw": step.pose.yaw,
            "rotation": step.pose.quaternion.tolist(),
            **({"pitch": step.pose.pitch} if recipe.actions.tilt_step_deg is not None else {}),
            "rgb": now.rgb, "history": history, history_column: list(step.history),
            "actions": labels, "actions_text": ", ".join(label["text"] for label in labels),
            "prompts": step_prompts(recipe.tasks, recipe.prompts, episode.instruction, len(step.history),
                                    recipe.future_actions, recipe.panorama.format),
        }
        if recipe.prompts.conversations:
            row.update(step_conversations(recipe, row, len(now.pano_rgb)))
        if recipe.panorama.enabled:
            row.update(pano_rgb=now.pano_rgb, pano_depth=now.pano_depth,
                       next_pano_rgb=nxt.pano_rgb, next_pano_depth=nxt.pano_depth)
            if recipe.depth.raw_mm:
                row.update(pano_depth_mm=now.pano_depth_mm, next_pano_depth_mm=nxt.pano_depth_mm)
        nbytes = now.nbytes + nxt.nbytes + sum(len(h["bytes"]) for h in history)
        rows.append((row, nbytes))
    # the path's frames, like the history: the merged steps' or every frame (history.source)
    path = range(len(episode.actions)) if recipe.history.source == "primitive" else step_frames
    picked = reasoning_indices(len(path), recipe.history.frames)
    frames = [encoded[path[i]].rgb for i in picked]
    reasoning = {**ids, "sample_id": f"{episode.split}/{episode.episode_id}", "frames": frames,
                 reasoning_index_feature(recipe).name: list(picked),
                 "prompt": reasoning_prompt(recipe.prompts, len(frames))}
    if recipe.prompts.conversations:
        reasoning[conversation_column(REASONING_TASK.name)] = conversation(
            reasoning["prompt"], answer(recipe.prompts, REASONING_TASK.name, episode.instruction.strip(),
                                        recipe.future_actions, recipe.panorama.format))
    return rows, (reasoning, sum(len(f["bytes"]) for f in frames))


def step_conversations(recipe, row: dict, num_faces: int) -> dict:
    """The conversation columns of a step ``row`` (with its prompts and actions_text filled in): the prompt,
    then the answer: the actions in words, or an image token per panorama face of the target."""
    config = recipe.prompts
    columns = {}
    for prompt in row["prompts"]:
        name = prompt["task"]
        target = row["actions_text"] if name == "action" else image_answer(config, num_faces)
        columns[conversation_column(name, prompt["with_instruction"])] = conversation(
            prompt["text"], answer(config, name, target, recipe.future_actions, recipe.panorama.format))
    return columns


def frame_rows(episode, recipe, poses, encoded: dict[int, EncodedPose]) -> list[tuple[dict, int]]:
    """Rows of table frames of one episode: ``[(frame_row, image_bytes)]``, one per frame in order, from its
    frame ``poses`` (``replay(episode)``) and their encoded poses by frame."""
    steps = frame_step_indices(episode.actions, recipe.actions)
    rows = []
    for f, pose in enumerate(poses):
        rgb = encoded[f].rgb
        rows.append(({"sample_id": f"{episode.split}/{episode.episode_id}/f{f}", **episode_values(episode),
                      "frame_index": f, "action": int(episode.actions[f - 1]) if f else -1,
                      "step": steps[f], "position": pose.position.tolist(),
                      "rotation": pose.quaternion.tolist(), "rgb": rgb,
                      **({"depth_mm": encoded[f].depth_mm} if recipe.depth.raw_mm else {})},
                     len(rgb["bytes"]) + (len(encoded[f].depth_mm["bytes"]) if recipe.depth.raw_mm else 0)))
    return rows


def extra_values(episode, columns, reader_format: str | None = None) -> dict:
    """``episode.extra``'s values of the extra ``columns`` (None where it lacks one) in a build reading
    ``reader_format`` episodes; InputError naming the field when a value does not fit its column's type (a
    custom reader's ``extra``, integer tokens in an RxR-CE file)."""
    row = {}
    for feature in extra_features(columns, reader_format):
        name, item = feature.name, episode.extra.get(feature.name)
        arrow_type = feature.arrow_type
        try:
            pa.array([item], type=arrow_type)
        except (pa.ArrowInvalid, pa.ArrowTypeError, TypeError, ValueError, OverflowError):
            raise InputError("", f"episode {episode.episode_id}.extra.{name}",
                             f"{str(item)[:60]!r} does not fit the column's type {arrow_type}") from None
        row[name] = item
    return row


def task_info(recipe) -> dict:
    """Each enabled task's input and target columns, for meta/info.json."""
    tasks = {name: STEP_TASKS[name].to_info() for name in recipe.tasks if name in STEP_TASKS}
    if REASONING_TASK.name in recipe.tasks:
        tasks[REASONING_TASK.name] = {**REASONING_TASK.to_info(), "table": "reasoning"}
    return tasks
