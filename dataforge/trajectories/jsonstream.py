"""The top-level members of a large JSON file (``.json`` or ``.json.gz``), read one value at a time.

Augmented VLN data sets (EnvDrop, ScaleVLN) put hundreds of thousands of episodes in one VLN-CE file, so
``json.load`` would hold all of them at once. Here the file is decoded in chunks of ``CHUNK_CHARS`` characters
and each value is parsed by the standard library's C scanner (``json.JSONDecoder.raw_decode``) as soon as it
is complete, so memory holds one chunk and one value. No dependency: ijson would parse as fast with its C
backend, but it cannot hand back a value's raw text, which ``object_members`` stores unparsed.

Errors are those of ``json.loads`` on the whole file, naming the file: ``InputError(path, "", "invalid JSON:
<reason> at line L column C")``, "not UTF-8 text", "cannot read"; a top-level value of the wrong kind is a
``FieldError`` for the caller to place.
"""
from __future__ import annotations

import gzip
import io
import json
import re
import zlib
from collections.abc import Iterator
from pathlib import Path

from dataforge.errors import InputError
from dataforge.trajectories.fields import FieldError, type_name

CHUNK_CHARS = 1 << 20
MAX_VALUE_CHARS = 1 << 28  # a value still incomplete this far past its start is broken, not just long
_DECODER = json.JSONDecoder()
_WHITESPACE = re.compile(r"[ \t\n\r]*")


def array_items(path, key: str, what: str) -> Iterator[object]:
    """The parsed items of the array at the top-level ``key`` of the object in ``path``, in file order.

    FieldError(key, "missing") when the object has no ``key`` (known only at its end), FieldError(key,
    "expected a list of <what>") when it is not an array, FieldError("", ...) when the file is not an object.
    """
    reader = _Reader(Path(path))
    found = False
    for name in reader.object_keys():
        if name != key:
            reader.value()
            continue
        found = True
        if reader.peek() != "[":
            reader.value()
            raise FieldError(key, f"expected a list of {what}")
        reader.take("[")
        if reader.peek() == "]":
            reader.take("]")
            continue
        while True:
            yield reader.value()[0]
            if reader.take(",]") == "]":
                break
    if not found:
        raise FieldError(key, "missing")


def object_members(path) -> Iterator[tuple[str, str]]:
    """(key, the value's raw JSON text) of each member of the top-level object in ``path``, in file order."""
    reader = _Reader(Path(path))
    for name in reader.object_keys():
        _, start, end = reader.value()
        yield name, reader.text(start, end)


class _Reader:
    """A cursor over the decoded text of a file: ``buffer[pos:]`` is what is not consumed yet."""

    def __init__(self, path: Path):
        self.path = path
        try:
            raw = gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")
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
            value = self.value()[0]
            raise FieldError("", f"expected an object, got {type_name(value)}")
        self.take("{")
        if self.peek() == "}":
            self.take("}")
        else:
            while True:
                if self.peek() != '"':
                    raise self.error("Expecting property name enclosed in double quotes", self.pos)
                key = self.value()[0]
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

    def value(self) -> tuple[object, int, int]:
        """The next JSON value, parsed, and where its text lies in the buffer: [start, end), valid until the
        next read."""
        self.peek()
        while True:
            try:
                parsed, end = _DECODER.raw_decode(self.buffer, self.pos)
                # a number that ends where the buffer ends may go on in the next chunk
                if end < len(self.buffer) or self.eof:
                    start, self.pos = self.pos, end
                    return parsed, start, end
            except json.JSONDecodeError as err:
                if self.eof or len(self.buffer) - self.pos > MAX_VALUE_CHARS:
                    raise self.error(err.msg, err.pos) from None
            except RecursionError:
                raise InputError(self.path, "", "JSON nested too deeply") from None
            self._fill()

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
        self.buffer += chunk
        return True
