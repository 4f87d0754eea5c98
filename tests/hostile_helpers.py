"""Helpers of the hostile-input tests: the real CLI in a child process, and glTF files written by hand (JSON
plus binary buffers) to edit into hostile ones."""
import base64
import json
import os
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def dataforge(*argv, cwd=None, env: dict | None = None, timeout: float = 120) -> tuple[int, list[str], str]:
    """``python -m dataforge.cli *argv`` in a child process: (exit code, stderr lines, stdout)."""
    environment = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
                   **(env or {})}
    run = subprocess.run([sys.executable, "-m", "dataforge.cli", "-q", *map(str, argv)], capture_output=True,
                         text=True, cwd=cwd, env=environment, timeout=timeout)
    return run.returncode, run.stderr.splitlines(), run.stdout


def refused(result, *expected: str) -> str:
    """The one error line of a command refused as bad input (exit 2), which holds every ``expected`` text."""
    code, err, _ = result
    assert code == 2 and len(err) == 1 and err[0].startswith("dataforge: error: "), (code, err)
    for text in expected:
        assert text in err[0], (text, err[0])
    return err[0]


# ------------------------------------------------------------------ glTF by hand

def quad_gltf() -> tuple[dict, bytes]:
    """(glTF JSON, binary buffer) of one 2 x 2 m quad on the floor (y = 0), indexed, in one buffer: views 0
    (positions, 4 x VEC3 float) and 1 (indices, 6 x uint16); node 0 instances mesh 0."""
    positions = np.array([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], np.float32)
    indices = np.array([0, 2, 1, 0, 3, 2], np.uint16)
    binary = positions.tobytes() + indices.tobytes()
    document = {
        "asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3",
                       "min": [-1, 0, -1], "max": [1, 0, 1]},
                      {"bufferView": 1, "componentType": 5123, "count": 6, "type": "SCALAR"}],
        "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 48},
                        {"buffer": 0, "byteOffset": 48, "byteLength": 12}],
        "buffers": [{"byteLength": len(binary)}],
    }
    return document, binary


def glb_bytes(document: dict, binary: bytes | None = None) -> bytes:
    """A .glb file of ``document`` and its BIN chunk (none when ``binary`` is None)."""
    text = json.dumps(document).encode()
    text += b" " * (-len(text) % 4)
    chunks = struct.pack("<II", len(text), 0x4E4F534A) + text
    if binary is not None:
        binary = binary + b"\0" * (-len(binary) % 4)
        chunks += struct.pack("<II", len(binary), 0x004E4942) + binary
    return b"glTF" + struct.pack("<II", 2, 12 + len(chunks)) + chunks


def data_uri(data: bytes) -> str:
    return "data:application/octet-stream;base64," + base64.b64encode(data).decode()
