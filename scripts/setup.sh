#!/usr/bin/env bash
# Set up this checkout on a Debian/Ubuntu machine (`./dev setup` runs this; so do `./dev demo` and
# `./dev test`): the system packages below (apt, as root or with sudo), a Python >= 3.10, the project's
# virtual environment .venv, and dataforge in it, editable, with all its extras. A rerun skips what is done:
# packages are checked with dpkg-query, and pip runs only when the stamp .venv/dataforge-setup.sha256 (a hash
# of pyproject.toml, this script and .venv's Python version) no longer matches. PYTHON=/path/to/python3.X
# picks the interpreter .venv is made from (default: python3 on PATH).
set -euo pipefail
cd "$(dirname "$0")/.."

# One package a line. The Python interpreter and its venv module are added further down when missing.
SYSTEM_PACKAGES=(
  libusb-1.0-0        # open3d's native library links it
  fonts-dejavu-core   # `dataforge preview`: Latin script
  fonts-lohit-deva    # `dataforge preview`: Devanagari (RxR Hindi)
  fonts-lohit-telu    # `dataforge preview`: Telugu (RxR)
  libegl1             # the gl renderer: the EGL loader (libglvnd) ...
  libgl1              # ... and the OpenGL one
  libegl-mesa0        # the gl renderer on the CPU: Mesa's EGL ...
  libgl1-mesa-dri     # ... and its llvmpipe driver (a GPU needs its driver's EGL instead of Mesa's)
  libgbm1             # Mesa's EGL needs it for a surfaceless context
)
VENV=.venv
STAMP="$VENV/dataforge-setup.sha256"
MIN_PYTHON=3.10

say() { echo "setup: $*"; }
fail() { echo "setup: error: $*" >&2; exit 1; }

missing_packages() {  # the arguments that dpkg does not list as installed
  local package
  for package in "$@"; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || echo "$package"
  done
}

apt_install() {  # apt_install PACKAGE...: as root, or through sudo
  local sudo=()
  if [ "$(id -u)" -ne 0 ]; then
    command -v sudo >/dev/null || fail "installing $* needs root or sudo"
    sudo=(sudo)
  fi
  say "apt-get install $*"
  "${sudo[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

ensure_system_packages() {
  if ! command -v dpkg-query >/dev/null; then
    say "not a Debian/Ubuntu machine (no dpkg-query): install the equivalents of ${SYSTEM_PACKAGES[*]} yourself"
    return
  fi
  local missing
  missing=$(missing_packages "${SYSTEM_PACKAGES[@]}")
  if [ -n "$missing" ]; then
    # shellcheck disable=SC2086  # one package name a word
    apt_install $missing
  else
    say "system packages installed"
  fi
}

base_python() {  # prints the interpreter to make .venv from, installing python3 with apt when there is none
  local python="${PYTHON:-python3}"
  if ! command -v "$python" >/dev/null; then
    [ -z "${PYTHON:-}" ] && command -v dpkg-query >/dev/null || fail "no $python on PATH: install Python >= $MIN_PYTHON"
    apt_install python3 python3-venv >&2
  fi
  "$python" -c "import sys; sys.exit(sys.version_info < tuple(map(int, '$MIN_PYTHON'.split('.'))))" \
    || fail "dataforge needs Python >= $MIN_PYTHON; $(command -v "$python") is $("$python" -V 2>&1)." \
            "Put a newer python3 first on PATH, or name it: PYTHON=/usr/bin/python3.11 ./dev setup"
  echo "$python"
}

ensure_venv_module() {  # Debian and Ubuntu ship venv's ensurepip apart, as python3.X-venv
  local python="$1" version prefix
  "$python" -c "import ensurepip, venv" 2>/dev/null && return
  read -r version prefix < <("$python" -c "import sys; print('%d.%d' % sys.version_info[:2], sys.base_prefix)")
  [ "$prefix" = /usr ] && command -v dpkg-query >/dev/null \
    || fail "$(command -v "$python") has no ensurepip/venv module, so it cannot make $VENV"
  apt_install "python$version-venv"
}

ensure_venv() {
  if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -S -c "" 2>/dev/null; then
    return
  fi
  # A .venv whose interpreter is gone (its Python was removed or upgraded) cannot be repaired: make it again.
  [ -e "$VENV" ] && say "$VENV does not run; making it again" && rm -rf "$VENV"
  local python
  python=$(base_python)
  ensure_venv_module "$python"
  say "making $VENV with $("$python" -V 2>&1)"
  "$python" -m venv "$VENV"
}

setup_hash() {  # what the pip step depends on
  cat pyproject.toml scripts/setup.sh "$VENV/pyvenv.cfg" | sha256sum | cut -d' ' -f1
}

ensure_package() {
  local wanted
  wanted=$(setup_hash)
  if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$wanted" ]; then
    say "$VENV up to date (pip skipped)"
    return
  fi
  rm -f "$STAMP"  # an interrupted install leaves no stamp, so the next run installs again
  say "pip install -e .[all] into $VENV (a few minutes the first time)"
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[all]"
  echo "$wanted" >"$STAMP"
}

ensure_system_packages
ensure_venv
ensure_package
