"""A built dataset checked against its own manifest before it is read: a dataset folder is untrusted input
(it may have been downloaded, copied in part, or edited).

    description, manifest = checked_dataset("build/demo")          # InputError: one line naming what is wrong

Every reader (``export``, ``dataforge.open``, ``inspect``, ``preview``) calls it first, so none of them serves
a part of a dataset as if it were all of it. The cheap checks always run: every path meta/info.json or the
manifest names stays inside the dataset folder (relative, no ``..``, no symlink leading out), the balance
index's among them; every shard file
the manifest lists is there, a regular file, with its recorded size and, from its Parquet footer alone, its
recorded row count; every table's files are exactly the manifest's (no file missing, none unlisted); the
counts and the content hash agree. File hashes are read only with ``hashes=True`` (``validate`` checks
everything, images included).
"""
from __future__ import annotations

from contextlib import contextmanager

from .description import INFO, DatasetDescription, load_meta
from .errors import InputError, is_out_of_space
from .output_folder import MANIFEST_FILE
from .shards import dataset_hash
from .storage import open_storage

COUNTED_TABLES = ("steps", "reasoning")  # the tables the manifest's counts count rows of
_RECORD_KEYS = {"path": str, "bytes": int, "rows": int, "sha256": str}


def checked_dataset(dataset_dir, storage_options: dict | None = None,
                    hashes: bool = False) -> tuple[DatasetDescription, dict]:
    """(description, manifest) of the finished build in ``dataset_dir`` (a folder, an object store URI with
    ``storage_options``, or a storage) once it passed the checks in the module docstring; InputError naming
    the metadata file, the key and the file that is missing or differs."""
    storage = open_storage(dataset_dir, storage_options)
    if not storage.is_folder():
        raise InputError(storage, "", "no such dataset folder")
    description = DatasetDescription.read(storage)
    manifest = load_meta(storage, "manifest")
    source = f"{storage.location}/{MANIFEST_FILE}"
    shards = _shards(manifest, source)
    listed: dict[str, set[str]] = {table: set() for table in description.tables}
    for i, shard in enumerate(shards):
        for table, record in shard["files"].items():
            key = f"shards[{i}].files.{table}"
            if table not in description.tables:
                raise InputError(source, key, f"a table that {INFO} does not describe")
            _check_file(storage, record, description.tables[table].features, source, key, hashes)
            listed[table].add(record["path"])
        for table in description.tables:
            if table not in shard["files"]:
                raise InputError(source, f"shards[{i}].files", f"no file of table {table!r}")
    for table, info in description.tables.items():
        _check_table_files(storage, table, info, listed[table])
    if description.balance is not None:  # the balance index (dataforge.balance), read by balanced reads
        source_info = f"{storage.location}/{INFO}"
        require_inside(storage, description.balance.file, source_info, "balance.file")
        if not storage.is_file(description.balance.file):
            raise InputError(source_info, "balance.file", f"{description.balance.file} is missing (or not a "
                                                          "regular file)")
    _check_totals(storage, description, manifest, shards, source)
    return description, manifest


@contextmanager
def reading_rows(name):
    """Turn an error pyarrow raises while decoding rows of the dataset's Parquet file ``name`` (a page that the
    cheap checks do not read is corrupt: ArrowInvalid, an OSError) into an InputError naming the file; a full
    disk stays what it is."""
    try:
        yield
    except (OSError, ValueError) as err:  # pyarrow's ArrowInvalid is a ValueError, ArrowIOError an OSError
        if is_out_of_space(err):
            raise
        raise InputError(name, "", f"rows do not decode ({' '.join(str(err).split())}); the file changed after "
                                   "the build (dataforge validate checks every file)") from None


def require_inside(storage, relative, source: str, field: str) -> None:
    """InputError naming ``source`` and ``field`` unless ``relative`` (a path or glob a dataset's metadata
    names) is relative and stays inside the dataset folder, symlinks followed: the one check for every such
    path."""
    if not isinstance(relative, str) or not relative or not storage.inside(relative):
        raise InputError(source, field, f"{relative!r} leads outside the dataset folder; every path a dataset's "
                                        "metadata names is relative to it and stays inside it")


def _shards(manifest, source: str) -> list[dict]:
    """The manifest's shard records, their shape checked (a file record: path, bytes, rows, sha256; the
    episodes a list of ids)."""
    if not isinstance(manifest, dict):
        raise InputError(source, "", "expected an object")
    shards = manifest.get("shards")
    if not isinstance(shards, list):
        raise InputError(source, "shards", "missing or not a list")
    for i, shard in enumerate(shards):
        files = shard.get("files") if isinstance(shard, dict) else None
        if not isinstance(files, dict):
            raise InputError(source, f"shards[{i}].files", "missing or not an object")
        episodes = shard.get("episodes", [])
        if not isinstance(episodes, list) or not all(isinstance(e, str) for e in episodes):
            raise InputError(source, f"shards[{i}].episodes", "not a list of episode ids")
        for table, record in files.items():
            for name, kind in _RECORD_KEYS.items():
                value = record.get(name) if isinstance(record, dict) else None
                if not isinstance(value, kind) or isinstance(value, bool):
                    raise InputError(source, f"shards[{i}].files.{table}.{name}", "missing or mistyped")
    return shards


def _check_file(storage, record: dict, columns, source: str, key: str, hashes: bool) -> None:
    """One shard file: inside, there, a regular file, its recorded size, its footer's row count and column
    names (``columns``, the table's in meta/info.json) and, with ``hashes``, its sha256."""
    import pyarrow.parquet as pq

    path = record["path"]
    require_inside(storage, path, source, f"{key}.path")
    if not storage.is_file(path):
        raise InputError(source, key, f"{path} is missing (or not a regular file): the dataset is incomplete")
    size = storage.size(path)
    if size != record["bytes"]:
        raise InputError(source, key, f"{path} is {size} bytes, the manifest says {record['bytes']}: the file "
                                      "is cut short or was replaced")
    try:
        footer = pq.ParquetFile(storage.open_input(path))
        rows, names = footer.metadata.num_rows, footer.schema_arrow.names
    except (OSError, ValueError) as err:  # pyarrow's ArrowInvalid is a ValueError
        raise InputError(source, key, f"{path} is not readable Parquet ({' '.join(str(err).split())})") from None
    if rows != record["rows"]:
        raise InputError(source, key, f"{path} holds {rows} rows, the manifest says {record['rows']}")
    if sorted(names) != sorted(columns):
        raise InputError(source, key, f"{path} holds columns {sorted(names)}, not the table's {sorted(columns)} "
                                      f"in {INFO}: the file was replaced")
    if hashes and storage.sha256(path) != record["sha256"]:
        raise InputError(source, key, f"{path}: sha256 differs from the manifest (the file changed after the build)")


def _check_table_files(storage, table: str, info, listed: set[str]) -> None:
    """The files a reader finds for ``table`` (its glob, and each split's list) are the manifest's."""
    source = f"{storage.location}/{INFO}"
    require_inside(storage, info.path, source, f"tables.{table}.path")
    for split, files in info.split_files.items():
        for n, name in enumerate(files):
            field = f"tables.{table}.split_files.{split}[{n}]"
            require_inside(storage, name, source, field)
            if name not in listed:
                raise InputError(source, field, f"{name} is not a file of table {table!r} in {MANIFEST_FILE}")
    found = set(storage.glob(info.path))
    missing, unlisted = sorted(listed - found), sorted(found - listed)
    if missing:
        raise InputError(source, f"tables.{table}.path", f"{info.path!r} does not match {missing[0]}, which "
                                                         f"{MANIFEST_FILE} lists")
    if unlisted:
        raise InputError(source, f"tables.{table}.path", f"{unlisted[0]} is not listed in {MANIFEST_FILE} (left "
                                                         "by another build, or added by hand)")


def _check_totals(storage, description: DatasetDescription, manifest: dict, shards: list[dict], source: str) -> None:
    """The manifest's counts and content hash are those of its shard records, and meta/info.json's too."""
    counts = {"shards": len(shards),
              "episodes": sum(len(s.get("episodes", ())) for s in shards),
              **{table: sum(s["files"][table]["rows"] for s in shards if table in s["files"])
                 for table in COUNTED_TABLES}}
    if manifest.get("counts") != counts:
        raise InputError(source, "counts", f"{manifest.get('counts')} differ from its shards' {counts}")
    try:
        content_hash = dataset_hash(shards)
    except (KeyError, TypeError) as err:
        raise InputError(source, "shards", f"malformed record (no {err})") from None
    if manifest.get("content_hash") != content_hash:
        raise InputError(source, "content_hash", "does not match the shards' file hashes")
    info = f"{storage.location}/{INFO}"
    if description.content_hash != content_hash:
        raise InputError(info, "content_hash", f"differs from {MANIFEST_FILE}'s")
    if description.counts.to_dict() != counts:
        raise InputError(info, "counts", f"differ from {MANIFEST_FILE}'s")
