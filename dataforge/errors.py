"""One exception type for bad input: it names the file and the field, and the CLI turns it into exit code 2;
one for a full disk (``OutOfSpace``, exit code 1)."""
from __future__ import annotations

import errno
import os
from contextlib import contextmanager


class InputError(Exception):
    """Bad user input (recipe, episode file, mesh).

    ``str(err)`` is one line: ``<file>: <field>: <message>``; ``file`` or ``field`` may be empty.
    ``episode_id`` names the episode the problem is in, when it is in one (``on_error: skip`` lists it).
    """

    def __init__(self, file: object, field: str, message: str, episode_id: str | None = None):
        self.file = str(file) if file else ""
        self.field = field
        self.message = message
        self.episode_id = None if episode_id is None else str(episode_id)
        super().__init__(self.one_line())

    def __reduce__(self):  # survive pickling across worker processes and Ray tasks
        return (type(self), (self.file, self.field, self.message, self.episode_id))

    def one_line(self) -> str:
        parts = [p for p in (self.file, self.field) if p]
        return ": ".join(parts + [self.message]).replace("\n", " ")


class OutOfSpace(Exception):
    """The disk under ``folder`` is full (ENOSPC, or a quota): ``str(err)`` is one line naming the folder and
    saying that a rerun resumes. Not bad input: the CLI exits 1."""

    def __init__(self, folder: object, cause: str = "No space left on device"):
        self.folder = str(folder)
        self.cause = cause
        super().__init__(f"{folder}: {cause}; free some space and run the same command again: it resumes, "
                         "keeping the finished shards")

    def __reduce__(self):
        return (type(self), (self.folder, self.cause))


def is_out_of_space(err: BaseException) -> bool:
    """Whether ``err`` says a disk is full: errno ENOSPC or EDQUOT, or the message of either (pyarrow's
    errors and errors that crossed a process boundary as text carry no errno)."""
    if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    return isinstance(err, OSError) and any(os.strerror(code) in str(err) for code in (errno.ENOSPC, errno.EDQUOT))


class PolicyError(InputError):
    """A policy in the closed loop (``dagger.policy``) raised, did not answer in time or answered with an
    unknown action: one line naming the policy and the episode, exit code 2, never skipped (``on_error: skip``
    skips bad episodes, not a broken policy)."""


@contextmanager
def unusable_path(path, field: str, doing: str):
    """Turn an OSError raised in the block (a path under a file, a folder where a file goes, no permission),
    other than a full disk, into an InputError: ``<path>: <field>: cannot <doing>: <reason>``."""
    try:
        yield
    except OSError as err:
        if is_out_of_space(err):
            raise
        raise InputError(path, field, f"cannot {doing}: {err.strerror or err}") from None
