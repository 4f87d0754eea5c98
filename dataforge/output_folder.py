"""A dataset's output folder: its layout, the lock a build holds on it, what a rerun resumes, and cleaning up.

A shard's files are complete or absent (written under hidden temporary names, then renamed), and a shard is
done once its record ``meta/shards/<name>.json`` exists, so a rerun after a crash redoes exactly the shards
without a record. ``meta/build.json`` says what recipe and inputs the folder is being built from: the recipe
hash, a digest of the episode files, and each scene file's size, mtime and sha256. A rerun whose episode files
changed is refused; one whose scene file changed redoes that scene's shards (every shard is of one scene), so
old and new renders of a scene never mix and the result is what a fresh build from the new file writes.
"""
from __future__ import annotations

import json
import logging
import os
import shutil
import time
from contextlib import contextmanager
from pathlib import Path

from . import __version__
from .errors import InputError
from .shards import file_sha256, write_json_atomic

try:
    import fcntl
except ImportError:  # Windows: output folders are not locked
    fcntl = None

log = logging.getLogger(__name__)

SHARD_RECORDS_DIR = "meta/shards"
BUILD_FILE = "meta/build.json"
MANIFEST_FILE = "meta/manifest.json"
CARD_FILE = "README.md"
# What a build writes into its output folder; removed in this order, so that a removal cut short still leaves
# meta/build.json and the folder is still recognised as a build.
BUILD_OUTPUTS = ("data", CARD_FILE, "meta")
TEMP_PATTERN = ".*.tmp"  # the hidden name a file is written under before it is renamed into place
LOCK_WAIT_S = 10.0  # how long a build waits for another one (or a killed one's last workers) to release a folder


def shard_record_path(out_dir: Path, shard_name: str) -> Path:
    return Path(out_dir) / SHARD_RECORDS_DIR / f"{shard_name}.json"


def inside(out_dir: Path, relative: str | Path) -> bool:
    """Whether ``out_dir / relative`` resolves (symlinks followed) to a path inside ``out_dir``: records and
    manifests are read from the folder, so a path in them is untrusted (``../../etc/hostname``, absolute)."""
    root = Path(out_dir).resolve()
    return (root / relative).resolve().is_relative_to(root)


def check_inside(out_dir: Path, path: Path) -> Path:
    """``path``, a file a build is about to write, when it resolves inside ``out_dir``; else InputError naming
    the symlink on the way that leads out (no write follows a symlink out of the dataset folder)."""
    if inside(out_dir, path):
        return path
    relative = Path(path).relative_to(out_dir) if Path(path).is_relative_to(out_dir) else Path(path)
    for depth in range(1, len(relative.parts) + 1):
        step = Path(out_dir) / Path(*relative.parts[:depth])
        if not inside(out_dir, step):
            raise InputError(step, "output.dir", f"leads outside the dataset folder (to {step.resolve()}); "
                                                 "dataforge writes only inside it: remove the link")
    raise InputError(path, "output.dir", "is outside the dataset folder")


def check_no_link_out(out_dir: Path) -> None:
    """InputError when a symlink among what a build writes (data/, README.md, meta/) leads out of ``out_dir``."""
    for name in BUILD_OUTPUTS:
        top = Path(out_dir) / name
        check_inside(out_dir, top)
        if not top.is_dir():
            continue
        for folder, dirs, files in os.walk(top):  # links are checked, never followed
            for entry in dirs + files:
                check_inside(out_dir, Path(folder) / entry)


def _recorded_build(build_file: Path) -> dict:
    try:
        recorded = json.loads(build_file.read_text())
        return recorded if isinstance(recorded, dict) else {}
    except (OSError, ValueError):
        return {}


def write_build_file(out_dir: Path, digest: str, inputs: str, scenes: dict[str, dict]) -> None:
    """meta/build.json: what the folder is being built from (recipe hash, input fingerprint, scene files'
    fingerprints by scene id)."""
    write_json_atomic(out_dir / BUILD_FILE, {"recipe_hash": digest, "inputs": inputs, "scenes": scenes,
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


def forget_changed_scenes(out_dir: Path, plans: list, recorded: dict, current: dict[str, dict]) -> None:
    """Delete the shard records of the ``plans`` whose scene file is not the one recorded (or has no record),
    so that they are redone from the current file."""
    recorded = recorded if isinstance(recorded, dict) else {}
    for scene_id in sorted(current):
        known = recorded.get(scene_id)
        if isinstance(known, dict) and known.get("sha256") == current[scene_id]["sha256"]:
            continue
        shards = [plan for plan in plans if plan.scene_id == scene_id]
        done = [plan for plan in shards if shard_record_path(out_dir, plan.name).exists()]
        if done:
            log.warning("%s: the scene file changed since this folder was built; redoing its %d shard(s)",
                        shards[0].scene_path, len(done))
        for plan in done:
            shard_record_path(out_dir, plan.name).unlink()


def prepare_output_dir(out_dir: Path, digest: str, overwrite: bool, inputs: str = "") -> bool:
    """Prepare ``out_dir``; True when it already holds (part of) a build of this recipe and these inputs,
    to resume.

    A folder that holds a build of another recipe is replaced only with ``overwrite``; a folder that is not
    empty and holds no build (no meta/build.json) is never touched.
    """
    build_file = out_dir / BUILD_FILE
    if build_file.exists():
        recorded = _recorded_build(build_file)
        previous = str(recorded.get("recipe_hash", "")) or None
        if previous == digest and not overwrite:
            if recorded.get("inputs", "") != inputs:
                raise InputError(out_dir, "inputs", "the episode files changed since this folder was built; "
                                                    "pass --overwrite to rebuild it from the new files")
            return True
        if not overwrite:
            what = "a dataset" if (out_dir / MANIFEST_FILE).exists() else "an unfinished build"
            source = f"recipe hash {previous[:12]}" if previous else "unreadable meta/build.json"
            raise InputError(out_dir, "output.dir", f"holds {what} of another recipe ({source}; this one is "
                                                    f"{digest[:12]}); pass --overwrite to replace it")
        remove_build_files(out_dir)
    elif out_dir.exists() and any(out_dir.iterdir()):
        raise InputError(out_dir, "output.dir", "exists, is not empty and holds no dataforge build "
                                                "(no meta/build.json); choose another folder")
    return False


def remove_build_files(out_dir: Path) -> None:
    """Delete what a build wrote into ``out_dir`` (data/, README.md, meta/), nothing else."""
    for name in BUILD_OUTPUTS:
        target = out_dir / name
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)


def remove_stale_temps(out_dir: Path) -> None:
    """Delete hidden temporary files that a killed build left (their shards have no record and are redone)."""
    for temp in list(Path(out_dir).rglob(TEMP_PATTERN)):
        temp.unlink(missing_ok=True)


def done_records(out_dir: Path, plans: list) -> dict[str, dict]:
    """Records of the shards of ``plans`` that an earlier run finished: a readable record of the same episodes,
    and its files (one per table) there with the recorded sizes and sha256 digests. Every other shard is redone."""
    done = {}
    for plan in plans:
        record = _read_record(shard_record_path(out_dir, plan.name))
        if record is not None and _record_matches(record, plan, out_dir):
            done[plan.name] = record
    return done


def _read_record(path: Path) -> dict | None:
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


def _record_matches(record: dict, plan, out_dir: Path) -> bool:
    try:
        recorded = record["sources"] + [s["episode_id"] for s in record["skipped"]]
        files = list(record["files"].values())
        same_episodes = sorted(recorded) == sorted(plan.episode_ids)
        # the same recipe (a resumed build) writes the same tables: steps, reasoning and maybe frames
        return same_episodes and {"steps", "reasoning"} <= set(record["files"]) and \
            all(_file_matches(out_dir, f) for f in files)
    except (KeyError, TypeError, AttributeError):
        return False


def _file_matches(out_dir: Path, file_record: dict) -> bool:
    """The recorded file is inside the folder, there, with its recorded size and sha256 (the size first: it
    costs no read)."""
    path = out_dir / file_record["path"]
    if not inside(out_dir, path):
        return False
    try:
        return path.stat().st_size == file_record["bytes"] and file_sha256(path) == file_record["sha256"]
    except OSError:
        return False


class OutputFolder:
    """One build's hold on its output folder: created (and locked) on ``open``; ``resuming`` tells whether it
    holds an earlier run of the same recipe; ``discard`` undoes a fresh build that failed."""

    def __init__(self, out_dir: Path):
        self.path = Path(out_dir)
        self.resuming = False
        self._created = outermost_missing(self.path)

    def prepare(self, digest: str, inputs: str, overwrite: bool, plans: list) -> None:
        """Check the folder may take this build, record what it is built from (``plans``' scene files among
        it), and, resuming, drop a killed run's temporary files and the shards of a scene file that changed."""
        check_no_link_out(self.path)
        self.resuming = prepare_output_dir(self.path, digest, overwrite, inputs)
        recorded = _recorded_build(self.path / BUILD_FILE).get("scenes", {}) if self.resuming else {}
        scenes = scene_fingerprints({plan.scene_id: plan.scene_path for plan in plans}, recorded)
        if self.resuming:
            remove_stale_temps(self.path)
            forget_changed_scenes(self.path, plans, recorded, scenes)
        write_build_file(self.path, digest, inputs, scenes)

    def done(self, plans: list) -> dict[str, dict]:
        """The finished shards' records (none unless resuming)."""
        return done_records(self.path, plans) if self.resuming else {}

    def discard(self) -> None:
        """Undo a failed fresh build: remove the folders it created, or what it wrote into a folder that was
        there. A resumed build keeps its finished shards."""
        if self.resuming:
            return
        if self._created is not None:
            shutil.rmtree(self._created, ignore_errors=True)
        else:
            remove_build_files(self.path)


def outermost_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself or a parent) that does not exist; None when ``path`` exists."""
    missing = None
    for folder in [path, *path.parents]:
        if folder.exists():
            break
        missing = folder
    return missing


@contextmanager
def output_lock(out_dir: Path):
    """Create ``out_dir`` if needed and hold an exclusive lock on it while the block runs.

    Forked workers share the lock, so the folder of a killed build stays locked until its last worker is
    gone. InputError when another build holds it for more than ``LOCK_WAIT_S`` seconds.
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise InputError(out_dir, "output.dir", f"cannot create the folder: {err.strerror or err}") from None
    if fcntl is None:
        yield
        return
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        deadline = time.monotonic() + LOCK_WAIT_S
        while True:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    raise InputError(out_dir, "output.dir", "another dataforge build is writing to this "
                                                            "folder") from None
                time.sleep(0.1)
            except OSError as err:  # a file system without locks (some network mounts)
                log.warning("cannot lock %s (%s); make sure no other build writes to it", out_dir, err.strerror)
                break
        yield
    finally:
        os.close(fd)
