"""A dataset's output folder: its layout, the lock a build holds on it, what a rerun resumes, and cleaning up.

A shard's files are complete or absent (written under hidden temporary names, then renamed; uploaded whole
to an object store), and a shard is done once its record ``meta/shards/<name>.json`` exists, so a rerun after
a crash redoes exactly the shards without a record. ``meta/build.json`` says what recipe and inputs the folder
is being built from: the recipe hash, a digest of the episode files, and each scene file's size, mtime and
sha256. A rerun whose episode files changed is refused; one whose scene file changed redoes that scene's
shards (every shard is of one scene), so old and new renders of a scene never mix and the result is what a
fresh build from the new file writes. Every read and write goes through a ``storage`` (a local folder or an
object store prefix); an object store prefix has no lock.
"""
from __future__ import annotations

import fnmatch
import json
import logging
import shutil
from pathlib import Path, PurePosixPath

from . import __version__
from .errors import InputError
from .shards import TEMP_PATTERN, file_sha256
from .storage import open_storage

log = logging.getLogger(__name__)

SHARD_RECORDS_DIR = "meta/shards"
BUILD_FILE = "meta/build.json"
MANIFEST_FILE = "meta/manifest.json"
CARD_FILE = "README.md"
# What a build writes into its output folder; removed in this order, so that a removal cut short still leaves
# meta/build.json and the folder is still recognised as a build.
BUILD_OUTPUTS = ("data", CARD_FILE, "meta")


def shard_record_name(shard_name: str) -> str:
    """A shard's record, relative to the dataset folder."""
    return f"{SHARD_RECORDS_DIR}/{shard_name}.json"


def _recorded_build(storage) -> dict:
    try:
        recorded = json.loads(storage.read_text(BUILD_FILE))
        return recorded if isinstance(recorded, dict) else {}
    except (OSError, ValueError):
        return {}


def write_build_file(storage, digest: str, inputs: str, scenes: dict[str, dict]) -> None:
    """meta/build.json: what the folder is being built from (recipe hash, input fingerprint, scene files'
    fingerprints by scene id)."""
    storage.write_json_atomic(BUILD_FILE, {"recipe_hash": digest, "inputs": inputs, "scenes": scenes,
                                           "dataforge": __version__})


def scene_fingerprints(scene_paths: dict[str, Path], recorded: dict) -> dict[str, dict]:
    """``{scene_id: {"bytes", "mtime_ns", "sha256"}}`` of each scene file. A file whose size and mtime are the
    ``recorded`` ones keeps its recorded sha256 unread (a resume does not read every mesh again); any other is
    hashed. InputError naming a scene file that cannot be read."""
    fingerprints = {}
    for scene_id, path in sorted(scene_paths.items()):
        try:
            stat = Path(path).stat()
            known = recorded.get(scene_id) if isinstance(recorded, dict) else None
            same_file = isinstance(known, dict) and (known.get("bytes"), known.get("mtime_ns")) == (stat.st_size,
                                                                                                  stat.st_mtime_ns)
            digest = known.get("sha256") if same_file else file_sha256(path)
        except OSError as err:
            raise InputError(path, "scene_id", f"cannot read the scene file: {err.strerror or err}") from None
        fingerprints[scene_id] = {"bytes": stat.st_size, "mtime_ns": stat.st_mtime_ns, "sha256": digest}
    return fingerprints


def forget_changed_scenes(storage, plans: list, recorded: dict, current: dict[str, dict]) -> None:
    """Delete the shard records of the ``plans`` whose scene file is not the one recorded (or has no record),
    so that they are redone from the current file."""
    recorded = recorded if isinstance(recorded, dict) else {}
    for scene_id in sorted(current):
        known = recorded.get(scene_id)
        if isinstance(known, dict) and known.get("sha256") == current[scene_id]["sha256"]:
            continue
        shards = [plan for plan in plans if plan.scene_id == scene_id]
        done = [plan for plan in shards if storage.is_file(shard_record_name(plan.name))]
        if done:
            log.warning("%s: the scene file changed since this folder was built; redoing its %d shard(s)",
                        shards[0].scene_path, len(done))
        for plan in done:
            storage.remove(shard_record_name(plan.name))


def prepare_output_dir(storage, digest: str, overwrite: bool, inputs: str = "") -> bool:
    """Prepare the folder ``storage``; True when it already holds (part of) a build of this recipe and these
    inputs, to resume.

    A folder that holds a build of another recipe is replaced only with ``overwrite``; a folder that is not
    empty and holds no build (no meta/build.json) is never touched (``check_writable``), except one that holds
    nothing but what a build stopped before writing meta/build.json leaves (an empty meta/, temporary files):
    it is taken as a fresh folder.
    """
    if storage.exists(BUILD_FILE):
        recorded = _recorded_build(storage)
        previous = str(recorded.get("recipe_hash", "")) or None
        if previous == digest and not overwrite:
            if recorded.get("inputs", "") != inputs:
                raise InputError(storage, "inputs", "the episode files changed since this folder was built; "
                                                    "pass --overwrite to rebuild it from the new files")
            return True
        if not overwrite:
            what = "a dataset" if storage.exists(MANIFEST_FILE) else "an unfinished build"
            source = f"recipe hash {previous[:12]}" if previous else "unreadable meta/build.json"
            raise InputError(storage, "output.dir", f"holds {what} of another recipe ({source}; this one is "
                                                    f"{digest[:12]}); pass --overwrite to replace it")
        remove_build_files(storage)
    else:
        check_writable(storage, "output.dir")
        remove_build_files(storage)  # a stopped build's empty folders and temporary files
        storage.remove_stale_temps()
    return False


def check_writable(storage, field: str, marker: str = BUILD_FILE, own: tuple[str, ...] = BUILD_OUTPUTS,
                   what: str = "build") -> None:
    """The one rule of every command that writes a folder (build, ablate, export): it writes into a folder
    that is empty, that holds its ``marker`` (a dataforge ``what`` made it), or that holds nothing but its
    ``own`` entries with no file in them but a stopped writer's temporary files; InputError naming ``field``
    for any other folder (the user's files are never written among, nor removed)."""
    if storage.is_empty() or storage.exists(marker) or _only_leftovers(storage, own):
        return
    raise InputError(storage, field, f"exists, is not empty and holds no dataforge {what} (no {marker}); "
                                     "choose another folder")


def _only_leftovers(storage, own: tuple[str, ...]) -> bool:
    """Everything in the folder is among ``own`` (top-level names) or a temporary file, and its only files are
    temporary ones."""
    def temporary(name: str) -> bool:
        return fnmatch.fnmatchcase(PurePosixPath(name).name, TEMP_PATTERN)

    return all(entry in own or temporary(entry) for entry in storage.entries()) and \
        all(temporary(name) for name in storage.list_files())


def remove_build_files(storage) -> None:
    """Delete what a build wrote into the folder (data/, README.md, meta/), nothing else; meta/build.json last,
    so that a removal cut short leaves a folder still recognised as a build (or one holding only leftovers)."""
    for name in BUILD_OUTPUTS:
        if name == "meta" and storage.exists(BUILD_FILE):
            for relative in storage.list_files("meta"):
                if relative != BUILD_FILE:
                    storage.remove(relative)
            storage.remove(BUILD_FILE)
        storage.remove(name)


def done_records(storage, plans: list) -> dict[str, dict]:
    """Records of the shards of ``plans`` that an earlier run finished: a readable record of the same episodes,
    and its files (one per table) there with the recorded sizes and sha256 digests. Every other shard is redone."""
    done = {}
    for plan in plans:
        record = _read_record(storage, shard_record_name(plan.name))
        if record is not None and _record_matches(record, plan, storage):
            done[plan.name] = record
    return done


def _read_record(storage, relative: str) -> dict | None:
    try:
        record = json.loads(storage.read_text(relative))
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _record_matches(record: dict, plan, storage) -> bool:
    """The record (untrusted, as the whole folder) is this plan's shard, its fields of the types a build
    writes, and its files are there unchanged."""
    try:
        recorded = record["sources"] + [s["episode_id"] for s in record["skipped"]]
        files = list(record["files"].values())
        same_episodes = sorted(recorded) == sorted(plan.episode_ids)
        same_shard = [record.get(key) for key in ("name", "index", "split", "scene_id")] == \
            [plan.name, plan.index, plan.split, plan.scene_id]
        well_typed = isinstance(record["episodes"], list) and all(isinstance(e, str) for e in record["episodes"]) \
            and all(type(f["rows"]) is int and type(f["bytes"]) is int for f in files)
        # the same recipe (a resumed build) writes the same tables: steps, reasoning and maybe frames
        return same_episodes and same_shard and well_typed and {"steps", "reasoning"} <= set(record["files"]) and \
            all(_file_matches(storage, f) for f in files)
    except (KeyError, TypeError, AttributeError):
        return False


def _file_matches(storage, file_record: dict) -> bool:
    """The recorded file is inside the folder, there, with its recorded size and sha256 (the size first: it
    costs no read)."""
    relative = file_record["path"]
    if not storage.inside(relative):
        return False
    try:
        return storage.size(relative) == file_record["bytes"] and storage.sha256(relative) == file_record["sha256"]
    except OSError:
        return False


class OutputFolder:
    """One build's hold on its output folder (a local folder or an object store prefix): ``lock`` while the
    build runs; ``resuming`` tells whether it holds an earlier run of the same recipe; ``discard`` undoes a
    fresh build that failed."""

    def __init__(self, location, storage_options: dict | None = None):
        self.storage = open_storage(location, storage_options)
        self.path = self.storage.location
        self.resuming = False
        self._created = self.storage.missing_root()

    def lock(self):
        """The storage's lock while the build runs (a local folder's flock; an object store has none)."""
        return self.storage.lock()

    def prepare(self, digest: str, inputs: str, overwrite: bool, plans: list) -> None:
        """Check the folder may take this build, record what it is built from (``plans``' scene files among
        it), and, resuming, drop a killed run's temporary files and the shards of a scene file that changed."""
        self.storage.check_no_link_out(BUILD_OUTPUTS)
        self.resuming = prepare_output_dir(self.storage, digest, overwrite, inputs)
        recorded = _recorded_build(self.storage).get("scenes", {}) if self.resuming else {}
        scenes = scene_fingerprints({plan.scene_id: plan.scene_path for plan in plans}, recorded)
        if self.resuming:
            self.remove_stale_temps()
            forget_changed_scenes(self.storage, plans, recorded, scenes)
        write_build_file(self.storage, digest, inputs, scenes)

    def remove_stale_temps(self) -> None:
        """Delete hidden temporary files that a killed build left (their shards have no record and are
        redone)."""
        self.storage.remove_stale_temps()

    def done(self, plans: list) -> dict[str, dict]:
        """The finished shards' records (none unless resuming)."""
        return done_records(self.storage, plans) if self.resuming else {}

    def discard(self) -> None:
        """Undo a failed fresh build: remove the folders it created, or what it wrote into a folder that was
        there. A resumed build keeps its finished shards."""
        if self.resuming:
            return
        if self._created is not None:
            shutil.rmtree(self._created, ignore_errors=True)
        else:
            remove_build_files(self.storage)
