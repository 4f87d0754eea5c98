#!/usr/bin/env bash
# Set up a fresh Debian/Ubuntu machine for dataforge: the system library open3d needs, then the package
# with its test extras (editable, from this checkout). Safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libusb-1.0-0 >/dev/null
fi

python -m pip install -q --disable-pip-version-check -e ".[test]"
