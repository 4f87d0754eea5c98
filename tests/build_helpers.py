"""Helpers of the build tests: small recipes from recipes/demo.yaml, the CLI in-process, editable demo splits.

``demo_cache`` is a fixture: a test module that imports it uses it for every test (it is autouse).
"""
import gzip
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml

from dataforge.cli import main
from dataforge.recipe import apply_overrides

MIB = 1 << 20
DEMO_RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "demo.yaml"
# 64 px images and 1 MB shards: one or two episodes per shard, a few hundred ms each
SMALL = {"camera.width": 64, "camera.height": 64, "panorama.face_size": 64, "history.frames": 2,
         "inputs.synthetic.episodes": 6, "output.shard_bytes": "1MB"}


@pytest.fixture(autouse=True)
def demo_cache(eco_cache, monkeypatch):
    """Generated demo houses go to the session's cache folder, for builds here and in subprocesses."""
    monkeypatch.setenv("DATAFORGE_CACHE", str(eco_cache))


def small_recipe(folder: Path, overrides: dict | None = None) -> Path:
    """recipes/demo.yaml made small (``SMALL``) plus dotted ``overrides``, written to ``folder/recipe.yaml``;
    its output folder is ``folder/out``."""
    data = apply_overrides(yaml.safe_load(DEMO_RECIPE.read_text()), {**SMALL, "output.dir": "out", **(overrides or {})})
    path = folder / "recipe.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def r2r_recipe(folder: Path, episodes_dir: Path, scenes_root: Path, overrides: dict | None = None) -> Path:
    """``small_recipe`` reading the R2R-CE split "demo" in ``episodes_dir`` with scenes under ``scenes_root``."""
    inputs = {"format": "r2r_ce", "path": str(episodes_dir), "split": "demo", "scenes_root": str(scenes_root),
              "up_axis": "y"}
    return small_recipe(folder, {"inputs": inputs, **(overrides or {})})


def run_cli(capsys, *argv) -> tuple[int, list[str], str]:
    """``dataforge *argv`` in this process: (exit code, stderr lines, stdout)."""
    code = main([str(a) for a in argv])
    captured = capsys.readouterr()
    return code, captured.err.splitlines(), captured.out


def demo_split(episodes_dir: Path, folder: Path):
    """A copy of the demo split in ``folder`` to edit: (episodes dir, episode file content, ground truth)."""
    target = folder / "episodes"
    shutil.copytree(episodes_dir, target)
    contents = [json.loads(gzip.decompress((target / "demo" / name).read_bytes()))
                for name in ("demo.json.gz", "demo_gt.json.gz")]
    return target, *contents


def write_split(episodes_dir: Path, episodes: dict, ground_truth: dict) -> None:
    """Write the edited episode file and ground truth of ``demo_split`` back."""
    for name, content in (("demo.json.gz", episodes), ("demo_gt.json.gz", ground_truth)):
        (episodes_dir / "demo" / name).write_bytes(gzip.compress(json.dumps(content).encode()))




def gzip_with_filler(prefix: bytes, filler: bytes, total_bytes: int, suffix: bytes) -> bytes:
    """A gzip file of ``prefix``, ``filler`` repeated to ``total_bytes``, then ``suffix``: each whole MiB of
    filler is one gzip member compressed once, so a file that inflates to gigabytes takes milliseconds to make
    (a 4 GB run of one character is about 4 MB of gzip)."""
    block = (filler * (MIB // len(filler) + 1))[:MIB]
    whole, rest = divmod(total_bytes, MIB)
    return b"".join([gzip.compress(prefix, mtime=0), gzip.compress(block, mtime=0) * whole,
                     gzip.compress(block[:rest], mtime=0), gzip.compress(suffix, mtime=0)])


def with_huge_instruction(episodes: dict, chars: int) -> bytes:
    """The gzipped episode file ``episodes`` (R2R-CE layout) with its first instruction ``chars`` characters long."""
    marker = "@@instruction@@"
    first = episodes["episodes"][0]
    edited = {**episodes, "episodes": [{**first, "instruction": {**first["instruction"], "instruction_text": marker}},
                                       *episodes["episodes"][1:]]}
    prefix, suffix = json.dumps(edited).encode().split(marker.encode())
    return gzip_with_filler(prefix, b"walk ahead ", chars, suffix)


# The child reports its own high-water mark (VmHWM) as it exits: a child's rusage ru_maxrss on Linux also counts
# the pages it held between fork and exec, that is the test process's own size at the time.
_MEASURED_CLI = """import atexit, runpy, sys
peak_path = sys.argv.pop(1)
def report():
    with open(peak_path, "w") as out:
        out.write(next(line for line in open("/proc/self/status") if line.startswith("VmHWM:")))
atexit.register(report)
runpy.run_module("dataforge.cli", run_name="__main__", alter_sys=True)
"""


def run_cli_measured(*argv, env: dict | None = None) -> tuple[int, str, int]:
    """``dataforge *argv`` in a child process: (exit code, stderr, the child's own peak resident set in MiB)."""
    with tempfile.TemporaryDirectory() as tmp:
        stderr_path, peak_path = Path(tmp) / "stderr", Path(tmp) / "peak"
        with stderr_path.open("wb") as stderr:
            code = subprocess.run([sys.executable, "-c", _MEASURED_CLI, str(peak_path), *map(str, argv)],
                                  stdout=subprocess.DEVNULL, stderr=stderr, env=env).returncode
        peak_kib = int(peak_path.read_text().split()[1])
        return code, stderr_path.read_text(), peak_kib // 1024
