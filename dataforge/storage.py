"""Where a dataset's files live: a local folder, or a prefix of an object store (``s3://bucket/prefix``, any
``pyarrow.fs`` file system).

    storage = open_storage("s3://bucket/datasets/r2r")      # or a local path
    storage.write_text_atomic("meta/info.json", text)
    storage.publish(local_file, "data/steps/shard-00000.parquet")

Paths inside a storage are relative, with forward slashes. Both keep a file complete or absent:
``LocalStorage`` writes under a hidden temporary name, fsyncs and renames; ``ObjectStorage`` uploads a file
that is complete on local disk in one request (a single PUT; above the store's part size, a multipart upload
that S3 shows only once completed). Object stores have no rename and no lock: nothing is ever staged in the
store, and one writer at a time per prefix is the user's to ensure.

Paths read from a dataset (records, manifests) are untrusted: ``inside`` says whether one stays in the dataset
(a local folder follows symlinks; an object store key may not climb out with ``..``), and ``check_inside``
refuses a write that would leave it.

Object store settings come from the standard variables (``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``,
``AWS_SECRET_ACCESS_KEY``, ``AWS_DEFAULT_REGION``, ...) or from ``options``, the keyword arguments of the
scheme's ``pyarrow.fs`` class (``output.storage_options`` in a recipe), which take precedence.
"""
from __future__ import annotations

import fnmatch
import hashlib
import json
import logging
import os
import posixpath
import shutil
import tempfile
import time
from contextlib import contextmanager, nullcontext
from pathlib import Path, PurePosixPath

from .errors import InputError, is_out_of_space, unusable_path
from .recipe import is_uri, uri_problem
from .shards import TEMP_PATTERN, json_text, write_text_atomic

try:
    import fcntl
except ImportError:  # Windows: output folders are not locked
    fcntl = None

log = logging.getLogger(__name__)

_BLOCK_BYTES = 1 << 20
_SECRET_OPTIONS = {"access_key", "secret_key", "session_token"}
MIN_PYARROW_FOR_S3 = 21  # S3FileSystem(allow_delayed_open=...)
LOCK_WAIT_S = 10.0  # how long a build waits for another one (or a killed one's last workers) to release a folder


def open_storage(location, options: dict | None = None):
    """The storage at ``location``: a local folder (a path) or an object store prefix (a URI); a storage is
    returned as it is. An object store is opened once per process (a forked worker opens its own: the S3
    client is not fork-safe)."""
    if isinstance(location, (LocalStorage, ObjectStorage)):
        return location
    if not is_uri(location):
        return LocalStorage(Path(location))
    problem = uri_problem(location)
    if problem:
        raise InputError(location, "", problem)
    key = (os.getpid(), location, json.dumps(options or {}, sort_keys=True))
    if key not in _opened:
        _opened[key] = ObjectStorage(location, options)
    return _opened[key]


_opened: dict[tuple, "ObjectStorage"] = {}


def _glob(files: list[str], pattern: str) -> list[str]:
    """The relative ``files`` that ``pattern`` matches part by part (``*`` stays within a folder), sorted."""
    parts = PurePosixPath(pattern).parts
    return sorted(f for f in files if len(PurePosixPath(f).parts) == len(parts)
                  and all(fnmatch.fnmatchcase(a, b) for a, b in zip(PurePosixPath(f).parts, parts)))


def _fixed_prefix(pattern: str) -> str:
    """The folders of ``pattern`` before its first wildcard: where to list."""
    fixed = []
    for part in PurePosixPath(pattern).parts[:-1]:
        if any(c in part for c in "*?["):
            break
        fixed.append(part)
    return "/".join(fixed)


def outermost_missing(path: Path) -> Path | None:
    """The outermost folder of ``path`` (itself or a parent) that does not exist; None when ``path`` exists."""
    missing = None
    for folder in [path, *path.parents]:
        if folder.exists():
            break
        missing = folder
    return missing


def _file_sha256(stream) -> str:
    h = hashlib.sha256()
    for block in iter(lambda: stream.read(_BLOCK_BYTES), b""):
        h.update(block)
    return h.hexdigest()


class LocalStorage:
    """A local folder (or a shared mount)."""

    is_local = True

    def __init__(self, root: Path):
        self.root = Path(root)
        self.location = self.root  # what the dataset is named by: a path here, the URI in an object store

    def __str__(self) -> str:
        return str(self.root)

    def path(self, relative: str) -> Path:
        return self.root / relative

    def staging_path(self, relative: str) -> Path:
        """Where a file is written before ``publish``: its final place (a local file is renamed into place by
        its writer)."""
        return self.path(relative)

    def publish(self, staged: Path, relative: str) -> None:
        """Nothing to do: ``staging_path`` is the final place."""

    def exists(self, relative: str = "") -> bool:
        return self.path(relative).exists()

    def is_folder(self) -> bool:
        return self.root.is_dir()

    def is_file(self, relative: str) -> bool:
        return self.path(relative).is_file()

    def size(self, relative: str) -> int | None:
        try:
            return self.path(relative).stat().st_size
        except OSError:
            return None

    def read_bytes(self, relative: str) -> bytes:
        return self.path(relative).read_bytes()

    def read_text(self, relative: str) -> str:
        return self.path(relative).read_text()

    def write_text_atomic(self, relative: str, text: str) -> None:
        write_text_atomic(self.path(relative), text)

    def write_json_atomic(self, relative: str, data) -> None:
        self.write_text_atomic(relative, json_text(data))

    def sha256(self, relative: str) -> str:
        with open(self.path(relative), "rb") as f:
            return _file_sha256(f)

    def inside(self, relative: str | Path) -> bool:
        """Whether ``relative`` resolves (symlinks followed) to a path inside the folder (a NUL names no file)."""
        if "\0" in str(relative):
            return False
        root = Path(os.path.realpath(self.root))  # realpath: a symlink loop is not an exception here
        return Path(os.path.realpath(root / relative)).is_relative_to(root)

    def check_inside(self, relative: str) -> None:
        """InputError naming the symlink on the way that leads ``relative``, a file about to be written, out of
        the folder (no write follows a symlink out of the dataset folder)."""
        if self.inside(relative):
            return
        parts = PurePosixPath(relative).parts
        for depth in range(1, len(parts) + 1):
            step = self.root / Path(*parts[:depth])
            if not self.inside(Path(*parts[:depth])):
                raise InputError(step, "output.dir", f"leads outside the dataset folder (to {step.resolve()}); "
                                                     "dataforge writes only inside it: remove the link")
        raise InputError(self.path(relative), "output.dir", "is outside the dataset folder")

    def check_no_link_out(self, names) -> None:
        """InputError when a symlink among ``names`` (top-level entries) or under them leads out of the folder."""
        for name in names:
            self.check_inside(name)
            top = self.path(name)
            if not top.is_dir():
                continue
            for folder, dirs, files in os.walk(top):  # links are checked, never followed
                for entry in dirs + files:
                    self.check_inside((Path(folder) / entry).relative_to(self.root).as_posix())

    @contextmanager
    def lock(self):
        """Create the folder if needed and hold an exclusive lock on it while the block runs.

        Forked workers share the lock, so the folder of a killed build stays locked until its last worker is
        gone. InputError when another build holds it for more than ``LOCK_WAIT_S`` seconds."""
        with unusable_path(self.root, "output.dir", "create the folder"):
            self.root.mkdir(parents=True, exist_ok=True)
        if fcntl is None:
            yield
            return
        fd = os.open(self.root, os.O_RDONLY)
        try:
            deadline = time.monotonic() + LOCK_WAIT_S
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    break
                except BlockingIOError:
                    if time.monotonic() > deadline:
                        raise InputError(self.root, "output.dir", "another dataforge build is writing to this "
                                                                  "folder") from None
                    time.sleep(0.1)
                except OSError as err:  # a file system without locks (some network mounts)
                    log.warning("cannot lock %s (%s); make sure no other build writes to it", self.root,
                                err.strerror)
                    break
            yield
        finally:
            os.close(fd)

    def missing_root(self) -> Path | None:
        """The outermost folder of the root (itself or a parent) that does not exist yet; None when it exists."""
        return outermost_missing(self.root)

    def remove_stale_temps(self) -> None:
        """Delete the hidden temporary files (``.*.tmp``) that a killed writer left."""
        for temp in list(self.root.rglob(TEMP_PATTERN)):
            temp.unlink(missing_ok=True)

    def glob(self, pattern: str) -> list[str]:
        """The files matching ``pattern`` (relative, ``*`` within a folder), sorted."""
        return _glob(self.list_files(_fixed_prefix(pattern)) if self.root.is_dir() else [], pattern)

    def open_input(self, relative: str) -> Path:
        """What pyarrow reads the file from: its path."""
        return self.path(relative)

    def list_files(self, relative: str = "") -> list[str]:
        """Every file under ``relative``, recursively, sorted."""
        return sorted(p.relative_to(self.root).as_posix() for p in self.path(relative).rglob("*") if p.is_file())

    def is_empty(self) -> bool:
        return not self.root.exists() or not any(self.root.iterdir())

    def entries(self) -> list[str]:
        """The names of the folder's top-level entries (files and folders, empty ones too), sorted."""
        return sorted(p.name for p in self.root.iterdir()) if self.root.is_dir() else []

    def remove(self, relative: str) -> None:
        target = self.path(relative)
        if target.is_dir():
            shutil.rmtree(target)
        else:
            target.unlink(missing_ok=True)


class ObjectStorage:
    """A prefix of an object store, through ``pyarrow.fs``."""

    is_local = False

    def __init__(self, uri: str, options: dict | None = None):
        self.uri = self.location = uri.rstrip("/")
        self.fs, self.base = _filesystem(self.uri, options or {})
        self.base = self.base.rstrip("/")
        self._staging: Path | None = None

    def __str__(self) -> str:
        return self.uri

    def key(self, relative: str) -> str:
        return f"{self.base}/{relative}" if relative else self.base

    def staging_path(self, relative: str) -> Path:
        """A local file to write ``relative`` into before ``publish`` uploads it (one folder per process)."""
        if self._staging is None:
            self._staging = Path(tempfile.mkdtemp(prefix="dataforge-upload-"))
        return self._staging / relative

    def publish(self, staged: Path, relative: str) -> None:
        """Upload the complete local file ``staged`` as ``relative`` and delete it."""
        with open(staged, "rb") as source, self.fs.open_output_stream(self.key(relative)) as target:
            target.upload(source)
        staged.unlink()

    def _info(self, relative: str):
        import pyarrow.fs as pafs

        info = self.fs.get_file_info(self.key(relative))
        return info if info.type == pafs.FileType.File else None

    def exists(self, relative: str = "") -> bool:
        return self.is_file(relative) or bool(self.list_files(relative))

    def is_folder(self) -> bool:
        """True when some file is under the prefix (a store has no empty folders); InputError naming the URI
        when the store cannot be reached (a wrong endpoint, no network): the first call of every reader."""
        try:
            return not self.is_empty()
        except OSError as err:
            if is_out_of_space(err):
                raise
            raise InputError(self.uri, "", f"cannot reach the object store (AWS_ENDPOINT_URL and friends): "
                                           f"{_first_words(err)}") from None

    def is_file(self, relative: str) -> bool:
        return self._info(relative) is not None

    def size(self, relative: str) -> int | None:
        info = self._info(relative)
        return None if info is None else info.size

    def read_bytes(self, relative: str) -> bytes:
        if self._info(relative) is None:
            raise FileNotFoundError(f"{self.uri}/{relative}")
        with self.fs.open_input_stream(self.key(relative)) as f:
            return f.read()

    def read_text(self, relative: str) -> str:
        return self.read_bytes(relative).decode("utf-8")

    def write_text_atomic(self, relative: str, text: str) -> None:
        with self.fs.open_output_stream(self.key(relative)) as f:
            f.write(text.encode("utf-8"))

    def write_json_atomic(self, relative: str, data) -> None:
        self.write_text_atomic(relative, json_text(data))

    def check_bucket(self) -> None:
        """InputError unless the bucket exists and can be listed with these credentials."""
        import pyarrow.fs as pafs

        bucket = self.base.split("/", 1)[0]
        try:
            found = self.fs.get_file_info(bucket).type == pafs.FileType.Directory
        except OSError as err:
            raise InputError(self.uri, "output.dir", f"cannot reach the bucket: {' '.join(str(err).split())}") \
                from None
        if not found:
            raise InputError(self.uri, "output.dir", f"bucket {bucket!r} does not exist")

    def sha256(self, relative: str) -> str:
        with self.fs.open_input_stream(self.key(relative)) as f:
            return _file_sha256(f)

    def inside(self, relative: str | Path) -> bool:
        """Whether the key ``relative`` stays under the prefix (not absolute, no climbing out with ``..``)."""
        text = PurePosixPath(relative).as_posix()
        normal = posixpath.normpath(text)
        return not text.startswith("/") and normal != ".." and not normal.startswith("../")

    def check_inside(self, relative: str) -> None:
        if not self.inside(relative):
            raise InputError(f"{self.uri}/{relative}", "output.dir", "is outside the dataset prefix")

    def check_no_link_out(self, names) -> None:
        """Nothing to check: an object store has no links."""

    def lock(self):
        """No lock (a store has none: one writer per prefix is the user's to ensure); the bucket is checked."""
        self.check_bucket()
        return nullcontext()

    def missing_root(self) -> None:
        """None: a prefix is never created, only the keys under it."""
        return None

    def remove_stale_temps(self) -> None:
        """Nothing to remove: files are staged on local disk, never in the store."""

    def glob(self, pattern: str) -> list[str]:
        return _glob(self.list_files(_fixed_prefix(pattern)), pattern)

    def open_input(self, relative: str):
        """A seekable pyarrow file (ranged reads, so a Parquet footer is read alone)."""
        return self.fs.open_input_file(self.key(relative))

    def list_files(self, relative: str = "") -> list[str]:
        import pyarrow.fs as pafs

        selector = pafs.FileSelector(self.key(relative), recursive=True, allow_not_found=True)
        start = len(self.base) + 1
        return sorted(info.path[start:] for info in self.fs.get_file_info(selector)
                      if info.type == pafs.FileType.File)

    def is_empty(self) -> bool:
        return not self.list_files()

    def entries(self) -> list[str]:
        """The top-level names of the keys under the prefix, sorted (a store has no empty folders)."""
        return sorted({name.split("/", 1)[0] for name in self.list_files()})

    def remove(self, relative: str) -> None:
        if self.is_file(relative):
            self.fs.delete_file(self.key(relative))
        for name in self.list_files(relative):
            self.fs.delete_file(self.key(name))


def _filesystem(uri: str, options: dict):
    """``(pyarrow file system, path inside it)`` for ``uri``; S3 takes its endpoint from $AWS_ENDPOINT_URL."""
    import pyarrow.fs as pafs

    scheme = uri.split("://", 1)[0].lower()
    secrets = sorted(set(options) & _SECRET_OPTIONS)
    if secrets:
        raise InputError(uri, f"output.storage_options.{secrets[0]}", "credentials belong in the environment "
                         "(AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, ...): the recipe is copied into meta/info.json")
    try:
        if scheme == "s3":
            _check_pyarrow_version(uri)
            # allow_delayed_open: a file smaller than a part goes up in one PutObject, not a multipart upload
            options = {"allow_delayed_open": True, **_s3_environment(), **options}
            return pafs.S3FileSystem(**options), uri.split("://", 1)[1]
        if options:
            raise InputError(uri, "output.storage_options", f"only s3:// takes storage options here; put "
                                                             f"{scheme} settings in the URI or the environment")
        return pafs.FileSystem.from_uri(uri)
    except (TypeError, ValueError, OSError, ImportError) as err:
        raise InputError(uri, "output.dir", f"cannot open the object store: {_first_words(err)}") \
            from None


def _first_words(err: BaseException, limit: int = 300) -> str:
    """An error's text on one line, at most ``limit`` characters (pyarrow lists every library path it tried)."""
    text = " ".join(str(err).split())
    return text if len(text) <= limit else text[:limit] + " ..."


def _check_pyarrow_version(uri: str) -> None:
    import pyarrow

    if int(pyarrow.__version__.split(".")[0]) < MIN_PYARROW_FOR_S3:
        raise InputError(uri, "output.dir", f"writing to S3 needs pyarrow >= {MIN_PYARROW_FOR_S3} (this is "
                                            f"{pyarrow.__version__}): pip install -U pyarrow")


def _s3_environment() -> dict:
    """S3FileSystem keywords from the environment that pyarrow does not read by itself."""
    endpoint = os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    return {"endpoint_override": endpoint} if endpoint else {}
