"""The top-level members of a large JSON file (``.json`` or ``.json.gz``), read one value at a time.

Augmented VLN data sets (EnvDrop, ScaleVLN) put hundreds of thousands of episodes in one VLN-CE file, so
``json.load`` would hold all of them at once. Here the file is decoded in chunks of ``CHUNK_CHARS`` characters
and each value is parsed by the standard library's C scanner (``json.JSONDecoder.raw_decode``) as soon as it
is complete, so memory holds one chunk and one value. No dependency: ijson would parse as fast with its C
backend, but it cannot hand back a value's raw text, which ``object_members`` stores unparsed.

Errors are those of ``json.loads`` on the whole file, naming the file: ``InputError(path, "", "invalid JSON:
<reason> at line L column C")``, "not UTF-8 text", "cannot read"; a top-level value of the wrong kind is a
``FieldError`` for the caller to place. The ``SizeCaps`` bound what is held: a value whose text runs past
``episode_bytes`` characters is refused (naming it: ``episodes[3]``, ``["17"]``) as soon as that much of it is
read, and a file whose text runs past ``file_bytes`` characters as soon as that much is inflated, so a gzip
bomb costs one capped value of memory and the time to inflate up to the cap. Characters of the decoded text
are counted: bytes for ASCII, never more than the bytes.
"""
from __future__ import annotations

import gzip
import io
import itertools
import json
import re
import zlib
from collections.abc import Iterator
from pathlib import Path

from dataforge.errors import InputError
from dataforge.recipe import DEFAULT_SIZE_CAPS, SizeCaps
from dataforge.trajectories.fields import FieldError, ReadReporter, disk_file, type_name

CHUNK_CHARS = 1 << 20
_DECODER = json.JSONDecoder()
_WHITESPACE = re.compile(r"[ \t\n\r]*")


def array_items(path, key: str, what: str, caps: SizeCaps = DEFAULT_SIZE_CAPS,
                on_read: ReadReporter | None = None) -> Iterator[object]:
    """The parsed items of the array at the top-level ``key`` of the object in ``path``, in file order;
    ``on_read``, when given, is told after each chunk how far into the file the reading is (progress).

    FieldError(key, "missing") when the object has no ``key`` (known only at its end), FieldError(key,
    "expected a list of <what>") when it is not an array, FieldError("", ...) when the file is not an object.
    """
    reader = _Reader(Path(path), caps, on_read)
    found = False
    for name in reader.object_keys():
        if name != key:
            reader.value(name)
            continue
        found = True
        if reader.peek() != "[":
            reader.value(key)
            raise FieldError(key, f"expected a list of {what}")
        reader.take("[")
        if reader.peek() == "]":
            reader.take("]")
            continue
        for i in itertools.count():
            yield reader.value(f"{key}[{i}]")[0]
            if reader.take(",]") == "]":
                break
    if not found:
        raise FieldError(key, "missing")


def object_members(path, caps: SizeCaps = DEFAULT_SIZE_CAPS) -> Iterator[tuple[str, str]]:
    """(key, the value's raw JSON text) of each member of the top-level object in ``path``, in file order."""
    reader = _Reader(Path(path), caps)
    for name in reader.object_keys():
        _, start, end = reader.value(f'["{name}"]')
        yield name, reader.text(start, end)


class _Reader:
    """A cursor over the decoded text of a file: ``buffer[pos:]`` is what is not consumed yet."""

    def __init__(self, path: Path, caps: SizeCaps, on_read: ReadReporter | None = None):
        self.path = path
        self.caps = caps
        self.chars_read = 0
        self.on_read = on_read
        try:
            raw = gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")
            self.file, self.file_bytes = disk_file(raw)
        except FileNotFoundError:
            raise InputError(path, "", "file not found") from None
        except OSError as err:
            raise InputError(path, "", f"cannot read: {err.strerror or err}") from None
        self.stream = io.TextIOWrapper(raw, encoding="utf-8", errors="strict")
        self.buffer, self.pos, self.eof = "", 0, False
        self.lines_before, self.columns_before = 0, 0  # of the text dropped from the buffer's front

    def object_keys(self) -> Iterator[str]:
        """The keys of the top-level object, each yielded with the cursor at its value (which the caller
        consumes); FieldError when the top-level value is not an object."""
        if self.peek() != "{":
            value = self.value("")[0]
            raise FieldError("", f"expected an object, got {type_name(value)}")
        self.take("{")
        if self.peek() == "}":
            self.take("}")
        else:
            while True:
                if self.peek() != '"':
                    raise self.error("Expecting property name enclosed in double quotes", self.pos)
                key = self.value("")[0]
                self.take(":")
                yield key  # the caller consumes the member's value before the next step
                if self.take(",}") == "}":
                    break
        if self.peek() != "":
            raise self.error("Extra data", self.pos)

    def peek(self) -> str:
        """The next character that is not white space ("" at the end of the file), not consumed."""
        while True:
            self.pos = _WHITESPACE.match(self.buffer, self.pos).end()
            if self.pos < len(self.buffer) or not self._fill():
                break
        return self.buffer[self.pos] if self.pos < len(self.buffer) else ""

    def take(self, expected: str) -> str:
        """Consume the next non-blank character, which must be one of ``expected``."""
        char = self.peek()
        if not char or char not in expected:  # json's own wording, so messages match json.loads'
            message = "Expecting ',' delimiter" if "," in expected else f"Expecting '{expected}' delimiter"
            raise self.error(message, self.pos)
        self.pos += 1
        return char

    def value(self, field: str) -> tuple[object, int, int]:
        """The next JSON value, parsed, and where its text lies in the buffer: [start, end), valid until the
        next read. ``field`` names it when it runs past ``caps.episode_bytes``."""
        self.peek()
        while True:
            try:
                parsed, end = _DECODER.raw_decode(self.buffer, self.pos)
                # a number that ends where the buffer ends may go on in the next chunk
                if end < len(self.buffer) or self.eof:
                    self._check_value_size(field, end)
                    start, self.pos = self.pos, end
                    return parsed, start, end
            except json.JSONDecodeError as err:
                if self.eof:
                    raise self.error(err.msg, err.pos) from None
            except RecursionError:
                raise InputError(self.path, "", "JSON nested too deeply") from None
            self._read_past(field)

    def _read_past(self, field: str) -> None:
        """Read on until the value starting at ``pos`` has twice the text it has now (or the cap's worth, or the
        file ends), so that parsing a long value again from its start after each read costs twice its length in
        all, not its length squared; InputError when it runs past ``caps.episode_bytes``."""
        self._check_value_size(field, len(self.buffer))
        target = min(2 * (len(self.buffer) - self.pos), self.caps.episode_bytes + 1)
        while len(self.buffer) - self.pos < target and self._fill():
            pass
        if self.pos == len(self.buffer) and not self.eof:
            self._fill()

    def _check_value_size(self, field: str, end: int) -> None:
        """InputError when the value starting at ``pos`` runs past ``caps.episode_bytes`` before ``end``."""
        if end - self.pos > self.caps.episode_bytes:
            raise InputError(self.path, field, f"over {self.caps.episode_bytes} bytes of JSON, the cap on one "
                                               "episode (inputs.max_episode_bytes); raise it to read this file")

    def text(self, start: int, end: int) -> str:
        return self.buffer[start:end]

    def error(self, message: str, position: int) -> InputError:
        line = self.lines_before + self.buffer.count("\n", 0, position) + 1
        newline = self.buffer.rfind("\n", 0, position)
        column = position - newline if newline >= 0 else self.columns_before + position + 1
        return InputError(self.path, "", f"invalid JSON: {message} at line {line} column {column}")

    def _fill(self) -> bool:
        """Read the next chunk (dropping the consumed text first); False at the end of the file."""
        if self.eof:
            return False
        if self.pos:
            dropped = self.buffer[: self.pos]
            newline = dropped.rfind("\n")
            self.lines_before += dropped.count("\n")
            self.columns_before = len(dropped) - newline - 1 if newline >= 0 else self.columns_before + len(dropped)
            self.buffer, self.pos = self.buffer[self.pos:], 0
        try:
            chunk = self.stream.read(CHUNK_CHARS)
        except UnicodeDecodeError as err:
            raise InputError(self.path, "", f"not UTF-8 text: {err.reason}") from None
        except (OSError, EOFError, zlib.error) as err:
            raise InputError(self.path, "", f"cannot read: {err or type(err).__name__}") from None
        if not chunk:
            self.eof = True
            return False
        self.chars_read += len(chunk)
        if self.on_read is not None:
            self.on_read(self.path, self.file.tell(), self.file_bytes)
        if self.chars_read > self.caps.file_bytes:
            raise InputError(self.path, "", f"inflates to over {self.caps.file_bytes} bytes, the cap on one episode "
                                            "file (inputs.max_episode_file_bytes); raise it to read this file")
        self.buffer += chunk
        return True
