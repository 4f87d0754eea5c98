"""`./dev setup`, the first step of `./dev demo` and `./dev test`: a rerun on a set-up checkout does nothing, a
changed pyproject.toml makes it install again, and a missing system package is installed with apt."""
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
UP_TO_DATE = "setup: .venv up to date (pip skipped)"
STANDIN_PYPROJECT = """[build-system]
requires = ["flit_core>=3.4"]  # small, so pip's isolated build takes less time than setuptools'
build-backend = "flit_core.buildapi"

[project]
name = "standin"
version = "{version}"
description = "A stand-in for dataforge"

[project.optional-dependencies]
all = []
"""


@pytest.fixture
def fake_apt(tmp_path):
    """Environment for `./dev setup` whose sudo runs its command and whose apt-get only logs its arguments
    (`update` succeeds, anything else fails): ``(env, calls)``, ``calls()`` the logged argument lines."""
    bin_dir, log = tmp_path / "fake-bin", tmp_path / "apt-get.log"
    bin_dir.mkdir()
    scripts = {"sudo": 'exec "$@"', "apt-get": f'echo "$*" >> "{log}"; [ "$1" = update ]'}
    for name, body in scripts.items():
        (bin_dir / name).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / name).chmod(0o755)
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    return env, lambda: log.read_text().splitlines() if log.exists() else []


@pytest.fixture
def standin_checkout(tmp_path):
    """A folder with the real dev and scripts/setup.sh and, in place of dataforge, a one-module project
    `standin` at version 1."""
    root = tmp_path / "checkout"
    (root / "scripts").mkdir(parents=True)
    shutil.copy2(REPO / "dev", root / "dev")
    shutil.copy2(REPO / "scripts" / "setup.sh", root / "scripts" / "setup.sh")
    (root / "standin.py").write_text("")
    (root / "pyproject.toml").write_text(STANDIN_PYPROJECT.format(version="1"))
    return root


def dev_setup(root: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([str(root / "dev"), "setup"], env=env, capture_output=True, text=True,
                          stdin=subprocess.DEVNULL)


def succeeded(result: subprocess.CompletedProcess) -> str:
    """The output of a run that must have succeeded."""
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


def test_setup_of_the_environment_these_tests_run_in_is_a_no_op(fake_apt):
    venv = REPO / ".venv"
    if Path(sys.prefix) != venv:
        pytest.skip("runs under ./dev test, in the checkout's .venv")
    env, apt_calls = fake_apt
    stamp = venv / "dataforge-setup.sha256"
    (dist_info,) = venv.glob("lib/python*/site-packages/vln_dataforge-*.dist-info")  # pip remakes it on install
    before = stamp.stat().st_mtime_ns, dist_info.stat().st_ino

    output = succeeded(dev_setup(REPO, env))

    assert UP_TO_DATE in output and "pip install" not in output
    assert (stamp.stat().st_mtime_ns, dist_info.stat().st_ino) == before
    assert apt_calls() == []


@pytest.mark.slow
def test_setup_installs_once_and_again_when_pyproject_changes(standin_checkout, fake_apt):
    env, apt_calls = fake_apt
    root = standin_checkout
    stamp = root / ".venv" / "dataforge-setup.sha256"

    def installed_version() -> str:
        return subprocess.run([str(root / ".venv" / "bin" / "python"), "-c",
                               "from importlib.metadata import version; print(version('standin'))"],
                              capture_output=True, text=True, check=True).stdout.strip()

    first = succeeded(dev_setup(root, env))
    assert "making .venv" in first and "pip install -e .[all]" in first and installed_version() == "1"
    first_stamp = stamp.read_text(), stamp.stat().st_mtime_ns

    assert UP_TO_DATE in succeeded(dev_setup(root, env))
    assert (stamp.read_text(), stamp.stat().st_mtime_ns) == first_stamp

    (root / "pyproject.toml").write_text(STANDIN_PYPROJECT.format(version="2"))
    again = succeeded(dev_setup(root, env))
    assert "making .venv" not in again and "pip install -e .[all]" in again and installed_version() == "2"
    assert stamp.read_text() != first_stamp[0]
    assert apt_calls() == []


def test_a_system_package_added_to_the_list_is_installed_with_apt(standin_checkout, fake_apt):
    if shutil.which("dpkg-query") is None:
        pytest.skip("not a Debian/Ubuntu machine")
    env, apt_calls = fake_apt
    setup_sh = standin_checkout / "scripts" / "setup.sh"
    setup_sh.write_text(setup_sh.read_text().replace("SYSTEM_PACKAGES=(\n",
                                                     "SYSTEM_PACKAGES=(\n  dataforge-no-such-package\n"))

    result = dev_setup(standin_checkout, env)

    # The installed packages are left alone; the fake apt-get fails the install, which stops the set-up.
    assert apt_calls() == ["update -qq", "install -y -qq --no-install-recommends dataforge-no-such-package"]
    assert result.returncode != 0 and not (standin_checkout / ".venv").exists()
