"""A full disk, for real: the build writes into a 2 MB tmpfs mounted in a private mount namespace (``unshare``,
so no mount outlives the test and no root is needed where user namespaces are allowed). The build stops with
one line naming the folder, exit 1, no temporary file is left, and after the disk grows the same command
resumes and finishes a dataset that validates. A full temporary folder (the ground-truth index in TMPDIR),
or any full disk met outside the output folder, names the folder that did not fit."""
import errno
import os
import shutil
import subprocess
import sys

import pytest

from dataforge import builder
from build_helpers import (demo_cache, demo_split, r2r_recipe, run_cli, small_recipe,  # noqa: F401 - autouse
                           write_split)


def run_on_a_small_tmpfs(disk, size: str, commands: list[str]) -> None:
    """Run the shell ``commands`` in a private user and mount namespace in which a tmpfs of ``size`` is mounted
    on the folder ``disk``; skip the test where this machine refuses such namespaces."""
    disk.mkdir()
    probe = ["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", f"mount -t tmpfs -o size=1m tmpfs {disk}"]
    if shutil.which("unshare") is None or subprocess.run(probe, capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs in a user and mount namespace here (unshare refused)")
    script = "\n".join([f"mount -t tmpfs -o size={size} tmpfs {disk} || exit 99", *commands])
    subprocess.run(["unshare", "--user", "--map-root-user", "--mount", "sh", "-c", script], check=True, timeout=300)


@pytest.mark.slow
def test_a_full_disk_is_one_line_naming_the_folder_and_a_rerun_resumes(tmp_path):
    disk, logs = tmp_path / "disk", tmp_path / "logs"
    logs.mkdir()
    recipe = small_recipe(tmp_path, {"inputs.limit": 2})  # two shards of about 1.5 MB each: the second does not fit
    out = disk / "out"
    build = f"{sys.executable} -m dataforge.cli -q build {recipe} --out {out}"
    run_on_a_small_tmpfs(disk, "2m", [
        f"{build} >{logs}/out1 2>{logs}/err1; echo $? >{logs}/code1",
        f"find {disk} -name '*.tmp' >{logs}/temps",
        f"mount -o remount,size=64m {disk}",
        f"{build} >{logs}/out2 2>{logs}/err2; echo $? >{logs}/code2",
        f"{sys.executable} -m dataforge.cli -q validate {out} >{logs}/validate 2>&1; echo $? >{logs}/code3",
    ])
    read = {name: (logs / name).read_text() for name in ("code1", "err1", "temps", "code2", "out2", "code3")}

    assert read["code1"].strip() == "1"
    assert read["err1"].splitlines() == [f"dataforge: error: {out}: No space left on device; free some space and "
                                         "run the same command again: it resumes, keeping the finished shards"]
    assert read["temps"] == ""
    assert read["code2"].strip() == "0" and "in 2 shards (1 already done)" in read["out2"], read
    assert read["code3"].strip() == "0", (logs / "validate").read_text()


@pytest.mark.slow
def test_a_full_temporary_folder_while_reading_the_ground_truth_is_one_line_naming_it(tmp_path, scene_demo):
    scenes_root, episodes_dir = scene_demo
    split, episodes, ground_truth = demo_split(episodes_dir, tmp_path)
    padding = {f"unused-{i}": {"actions": [1] * 500, "locations": [[0.0, 0.0, 0.0]] * 100} for i in range(1000)}
    write_split(split, episodes, {**ground_truth, **padding})  # 3.6 MB inflated, kept in the index in TMPDIR
    disk, logs = tmp_path / "tmp", tmp_path / "logs"
    logs.mkdir()
    recipe = r2r_recipe(tmp_path, split, scenes_root)
    run_on_a_small_tmpfs(disk, "1m", [
        f"TMPDIR={disk} {sys.executable} -m dataforge.cli -q build {recipe} 2>{logs}/err; echo $? >{logs}/code"])
    assert (logs / "code").read_text().strip() == "1"
    assert (logs / "err").read_text().splitlines() == [
        f"dataforge: error: {disk}: No space left on device; free some space and run the same command again: it "
        "resumes, keeping the finished shards"]
    assert not (tmp_path / "out").exists()


def test_a_full_disk_outside_the_output_folder_names_the_folder_of_the_file(tmp_path, capsys, monkeypatch):
    def disk_full(recipe, **options):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "cache" / "house.glb"))

    monkeypatch.setattr(builder, "plan_build", disk_full)  # as when the demo bundle is generated
    code, errors, _ = run_cli(capsys, "-q", "build", small_recipe(tmp_path))
    assert code == 1 and errors == [f"dataforge: error: {tmp_path / 'cache'}: No space left on device; free some "
                                    "space and run the same command again: it resumes, keeping the finished shards"]
