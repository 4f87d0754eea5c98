#!/usr/bin/env bash
# Set up a fresh Debian/Ubuntu machine for dataforge: the system packages it needs, then the package with
# its test extras (editable, from this checkout). Safe to rerun.
set -euo pipefail
cd "$(dirname "$0")/.."

# libusb-1.0-0: open3d's native library needs it. Fonts: `dataforge preview` draws English, Hindi and Telugu
# (RxR) instructions. EGL, libGL and Mesa's llvmpipe driver: the tests' reference rasteriser (pyrender, OpenGL
# on the CPU through EGL).
PACKAGES="libusb-1.0-0 fonts-dejavu-core fonts-lohit-deva fonts-lohit-telu libegl1 libegl-mesa0 libgl1 libgl1-mesa-dri"
MISSING=""
for package in $PACKAGES; do
  dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || MISSING="$MISSING $package"
done
if [ -n "$MISSING" ]; then
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $MISSING >/dev/null
fi

python -m pip install -q --disable-pip-version-check -e ".[test]"
