"""What a streaming read of a VLN-CE split must look up across episodes, kept on disk instead of in memory.

Two things: the ground truth by episode id, and the ids seen so far (duplicates are an error). R2R-CE's
``{split}_gt.json.gz`` is an object keyed by episode id whose order is not the episodes' order (val_seen's
starts "457", "731", "135" where the episodes start 1, 2, 3), so the two files cannot be walked side by side.
Instead one streaming pass appends each ground-truth entry's JSON text, unparsed, to a temporary SQLite
table, indexed by episode id once it is full (half the time of inserting into a table keyed by id: 68 s
instead of 134 s for 500K entries, whose random order makes every insert into a keyed table touch pages
all over it); entries are parsed when their episode asks for them. Memory stays flat in the number
of episodes; the temporary file (in the system's temporary folder, ``TMPDIR``) takes about the ground truth's
uncompressed size and is removed by ``close``. A temporary folder that fills up is an ``OSError`` ENOSPC naming
it, as any other full disk is.
"""
from __future__ import annotations

import errno
import json
import os
import sqlite3
import tempfile
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from dataforge.errors import InputError
from dataforge.recipe import DEFAULT_SIZE_CAPS, SizeCaps
from dataforge.trajectories.fields import FieldError
from dataforge.trajectories.jsonstream import object_members

GT_SHAPE = "expected an object mapping episode ids to {actions, locations}"
REPORT_ENTRIES = 1000


def reporting(items: Iterable, on_items: Callable[[int], None] | None) -> Iterator:
    """``items``, telling ``on_items(n)`` of every ``REPORT_ENTRIES`` passed on and of the rest at the end."""
    if on_items is None:
        yield from items
        return
    count = 0
    for count, item in enumerate(items, 1):
        yield item
        if count % REPORT_ENTRIES == 0:
            on_items(REPORT_ENTRIES)
    if count % REPORT_ENTRIES:
        on_items(count % REPORT_ENTRIES)


@contextmanager
def disk_full_named(folder: str):
    """sqlite's "database or disk is full" as the OSError ENOSPC of the database's ``folder`` (in ``TMPDIR``)."""
    try:
        yield
    except sqlite3.OperationalError as err:
        if "database or disk is full" not in str(err):
            raise
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), folder) from None


class SplitIndex:
    """The ground truth of one episode file at a time by episode id, and the ids seen so far with the file
    that gave each: several files may share one index (RxR-CE's roles, whose ids must be unique across them),
    each loading its own ground truth (``load_ground_truth``) before its episodes are read."""

    def __init__(self, gt_file: Path | None, caps: SizeCaps = DEFAULT_SIZE_CAPS,
                 on_ground_truth: Callable[[int], None] | None = None):
        self.caps = caps  # on the ground-truth files' entries and sizes (see jsonstream)
        self._folder = tempfile.TemporaryDirectory(prefix="dataforge-split-")
        self._db = sqlite3.connect(Path(self._folder.name) / "index.sqlite")
        self._db.executescript("PRAGMA journal_mode = OFF; PRAGMA synchronous = OFF;"
                               "CREATE TABLE gt (id TEXT, entry TEXT);"
                               "CREATE TABLE seen (id TEXT PRIMARY KEY, file INTEGER) WITHOUT ROWID;")
        self._files: list[Path] = []  # seen.file indexes it
        try:
            self.load_ground_truth(gt_file, on_ground_truth)
        except BaseException:
            self.close()
            raise

    def load_ground_truth(self, gt_file: Path | None, on_ground_truth: Callable[[int], None] | None = None) -> None:
        """Replace the ground truth with ``gt_file``'s (None: the file being read has none); ``on_ground_truth(n)``
        is told every ``REPORT_ENTRIES`` entries indexed, and of the rest at the end (progress)."""
        with self._db:
            self._db.execute("DROP INDEX IF EXISTS gt_id")
            self._db.execute("DELETE FROM gt")
        self.has_ground_truth = gt_file is not None
        if gt_file is None:
            return
        try:  # one transaction; a key given twice keeps its last entry (the highest rowid), as json.load does
            with self._disk_full_named(), self._db:
                self._db.executemany("INSERT INTO gt VALUES (?, ?)",
                                     reporting(object_members(gt_file, self.caps), on_ground_truth))
                self._db.execute("CREATE INDEX gt_id ON gt (id)")
        except FieldError:
            raise InputError(gt_file, "", GT_SHAPE) from None

    def ground_truth(self, episode_id: str):
        """The parsed ground-truth entry of ``episode_id``, None when it has none."""
        row = self._db.execute("SELECT entry FROM gt WHERE id = ? ORDER BY rowid DESC LIMIT 1",
                               (episode_id,)).fetchone()
        return None if row is None else json.loads(row[0])

    def earlier_file(self, episode_id: str, file: Path) -> Path | None:
        """Record that ``file`` gives ``episode_id``; the file that gave it before, None on its first sighting."""
        if not self._files or self._files[-1] != file:
            self._files.append(file)
        try:
            with self._disk_full_named():
                self._db.execute("INSERT INTO seen VALUES (?, ?)", (episode_id, len(self._files) - 1))
        except sqlite3.IntegrityError:
            row = self._db.execute("SELECT file FROM seen WHERE id = ?", (episode_id,)).fetchone()
            return self._files[row[0]]
        return None

    def _disk_full_named(self):
        return disk_full_named(self._folder.name)

    def close(self) -> None:
        self._db.close()
        self._folder.cleanup()
