"""One exception type for bad input: it names the file and the field, and the CLI turns it into exit code 2."""
from __future__ import annotations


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
