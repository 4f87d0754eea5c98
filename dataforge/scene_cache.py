"""The decoded-scene cache: a loaded scene's arrays (decoded textures, their mip levels, the geometry) written
once per scene file into one file, then memory-mapped read-only by every process that loads the scene.

Mapped pages are the page cache's: however many workers of a machine render a scene, its textures are in
memory once, and a second build decodes nothing. ``scenes.get_scene`` goes through it; this module only knows
named arrays and a JSON description, not scenes.

Where: ``$DATAFORGE_SCENE_CACHE`` (a folder; ``off`` turns the cache off), else ``scenes`` under
``$DATAFORGE_CACHE`` (else ``~/.cache/dataforge``), where the demo bundle is kept too. It is not under the
output folder: the same scenes serve every dataset built from them, and a machine's builds share the copy.

An entry is one file ``<key>.arrays``: a header (magic, its length and CRC-32, JSON: the scene's description,
each array's dtype, shape, offset and CRC-32) and
the arrays' raw bytes, each at a page-aligned offset. It is written under a temporary name and renamed into
place, one writer per key at a time (an ``flock`` on ``<key>.lock``, so concurrent workers decode a scene
once); a reader checks the magic, the header's CRC-32, the file's size and every array's CRC-32 (about 7 GB/s) and
treats an entry that fails any of them as missing: it is decoded and written again.
"""
from __future__ import annotations

import hashlib
import json
import logging
import mmap
import os
import struct
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .errors import InputError

try:
    import fcntl
except ImportError:  # not POSIX: concurrent writers each write, the last rename wins (same bytes)
    fcntl = None

CACHE_ENV = "DATAFORGE_SCENE_CACHE"
OFF = "off"
FORMAT = 2  # bump when the layout of an entry or of what a scene stores in it changes
MAGIC = b"dataforge-arrays"
HEADER_PREFIX = struct.Struct("<QI")  # the header's length and CRC-32
ALIGN = mmap.ALLOCATIONGRANULARITY
SUFFIX = ".arrays"

log = logging.getLogger(__name__)


def cache_root() -> Path:
    """Where dataforge keeps what it makes once per machine (the demo bundle, decoded scenes): $DATAFORGE_CACHE
    or ~/.cache/dataforge."""
    return Path(os.environ.get("DATAFORGE_CACHE", Path.home() / ".cache" / "dataforge"))


def cache_folder() -> Path | None:
    """The folder of the decoded-scene cache (see the module docstring); None when it is turned off."""
    setting = os.environ.get(CACHE_ENV, "").strip()  # blank is unset, not a folder named " "
    if setting.lower() == OFF:
        return None
    return Path(setting).expanduser() if setting else cache_root() / "scenes"


def cached_arrays(entry: Path, make) -> tuple[dict[str, np.ndarray], dict]:
    """The arrays (read-only, memory-mapped) and description of ``entry``, made by ``make()`` -> (arrays,
    description) and written first when the entry is missing or not whole, by one process at a time (the others
    wait for it, then map what it wrote). InputError naming ``CACHE_ENV`` when the cache cannot be written."""
    found = read_entry(entry)
    if found is None:
        try:
            with writer_lock(entry):
                found = read_entry(entry)  # another process may have written it while this one waited
                if found is None:
                    write_entry(entry, *make())  # what make() made is freed before it is mapped back
                    found = read_entry(entry)
        except OSError as err:
            raise InputError(entry.parent, CACHE_ENV, f"cannot write the decoded-scene cache: {err.strerror or err}; "
                                                      f"set {CACHE_ENV} to another folder, or to {OFF}") from None
    if found is None:
        raise InputError(entry, CACHE_ENV, f"the decoded-scene cache entry does not read back as written (set "
                                           f"{CACHE_ENV}={OFF} to build without the cache)")
    return found


def derived_entry(entry: Path, name: str) -> Path:
    """The entry of arrays made from those of ``entry`` (a renderer's tables of the scene), called ``name``:
    it names what made them (their code's hash), so that other code makes another entry."""
    return entry.with_name(f"{entry.name.removesuffix(SUFFIX)}-{name}{SUFFIX}")


def entry_path(folder: Path, identity: dict) -> Path:
    """The entry file for ``identity`` (JSON-able: what the arrays are decoded from and by what)."""
    digest = hashlib.sha256(json.dumps({"format": FORMAT, **identity}, sort_keys=True).encode()).hexdigest()
    return folder / f"{digest[:32]}{SUFFIX}"


@contextmanager
def writer_lock(entry: Path):
    """Held by the one process that decodes and writes ``entry``; the others wait here, then read it."""
    entry.parent.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield
        return
    with open(entry.with_suffix(".lock"), "a+b") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def write_entry(entry: Path, arrays: dict[str, np.ndarray], description: dict) -> None:
    """Write ``arrays`` and ``description`` (JSON-able) to ``entry`` atomically (temporary file, fsync, rename).
    Called with ``writer_lock`` held, so any other temporary file of the entry was left by a writer that was
    killed: it is removed."""
    for abandoned in entry.parent.glob(f".{entry.name}.*.tmp"):
        abandoned.unlink(missing_ok=True)
    index, offset = {}, 0
    for name, array in arrays.items():
        index[name] = {"dtype": array.dtype.str, "shape": list(array.shape), "offset": offset,
                       "bytes": array.nbytes, "crc32": zlib.crc32(np.ascontiguousarray(array).data)}
        offset = _aligned(offset + array.nbytes)
    header = json.dumps({"format": FORMAT, "description": description, "arrays": index}).encode()
    start = _aligned(len(MAGIC) + HEADER_PREFIX.size + len(header))
    temp = entry.with_name(f".{entry.name}.{os.getpid()}.tmp")
    try:
        with open(temp, "wb") as handle:
            handle.write(MAGIC + HEADER_PREFIX.pack(len(header), zlib.crc32(header)) + header)
            for name, array in arrays.items():
                handle.seek(start + index[name]["offset"])
                handle.write(np.ascontiguousarray(array).data)
            handle.truncate(start + offset)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(temp, entry)
    finally:
        temp.unlink(missing_ok=True)


def read_entry(entry: Path) -> tuple[dict[str, np.ndarray], dict] | None:
    """The arrays (read-only, memory-mapped) and description of ``entry``; None when there is none or it is
    not whole (bad magic or header, a wrong size, an array whose CRC-32 does not match)."""
    try:
        with open(entry, "rb") as handle:
            mapped = mmap.mmap(handle.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError):  # none there or none readable (writing it says why); an empty one cannot be mapped
        return None
    problem = _problem(mapped)
    if isinstance(problem, str):
        log.warning("decoded-scene cache: %s %s; decoding the scene again", entry, problem)
        mapped.close()
        return None
    start, header = problem
    arrays = {name: np.frombuffer(mapped, np.dtype(spec["dtype"]), int(np.prod(spec["shape"], dtype=np.int64)),
                                  start + spec["offset"]).reshape(spec["shape"])
              for name, spec in header["arrays"].items()}
    return arrays, header["description"]


def _problem(mapped: mmap.mmap) -> str | tuple[int, dict]:
    """What is wrong with a mapped entry (a sentence), or (offset of the arrays, header) when it is whole."""
    if mapped[:len(MAGIC)] != MAGIC or len(mapped) < len(MAGIC) + HEADER_PREFIX.size:
        return "does not start as an entry does"
    length, crc32 = HEADER_PREFIX.unpack_from(mapped, len(MAGIC))
    begin = len(MAGIC) + HEADER_PREFIX.size
    # a changed digit of a shape or of the description would still parse, and mislead the scene's loading
    if zlib.crc32(mapped[begin:begin + length]) != crc32:
        return "has a broken header (CRC-32 mismatch)"
    try:
        header = json.loads(mapped[begin:begin + length])
        arrays = header["arrays"]
    except (ValueError, KeyError, TypeError):
        return "has a broken header"
    if header.get("format") != FORMAT:
        return f"is of format {header.get('format')!r}, not {FORMAT}"
    start = _aligned(begin + length)
    end = max((start + spec["offset"] + spec["bytes"] for spec in arrays.values()), default=start)
    if len(mapped) < end:
        return f"is cut short ({len(mapped)} of {end} bytes)"
    view = memoryview(mapped)
    try:
        for name, spec in arrays.items():
            at = start + spec["offset"]
            if zlib.crc32(view[at:at + spec["bytes"]]) != spec["crc32"]:
                return f"has array {name!r} corrupt (CRC-32 mismatch)"
    finally:
        view.release()
    return start, header


def _aligned(offset: int) -> int:
    return -(-offset // ALIGN) * ALIGN
