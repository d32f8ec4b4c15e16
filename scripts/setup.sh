#!/usr/bin/env bash
# Set up ibl_dr on a fresh Debian/Ubuntu machine: system libraries (libLLVM >= 17 for Dr.Jit,
# Mesa EGL for headless OpenGL, python3-venv, Chromium for the report test) when missing, then
# .venv/ with the package and its dev tools. Safe to re-run; installs system packages only when they are missing, through apt
# as root (or sudo without a password); as a plain user with the packages present it needs no
# privileges.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
VENV=.venv

say() { printf 'setup: %s\n' "$*"; }

as_root() {
  if [ "$(id -u)" -eq 0 ]; then "$@"
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then sudo -n "$@"
  else return 1; fi
}

APT_UPDATED=0
apt_install() {
  if ! command -v apt-get >/dev/null 2>&1; then
    say "apt-get not available; install these yourself: $*"; return 1
  fi
  if [ "$APT_UPDATED" -eq 0 ]; then
    as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq || return 1
    APT_UPDATED=1
  fi
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "$@"
}

need_pkgs=()

# 1. Python >= 3.11 with venv.
if ! command -v "$PYTHON" >/dev/null 2>&1; then need_pkgs+=(python3 python3-venv); fi
if command -v "$PYTHON" >/dev/null 2>&1; then
  "$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || {
    say "$PYTHON is $("$PYTHON" -V 2>&1); ibl_dr needs Python >= 3.11"; exit 1; }
  "$PYTHON" -c 'import ensurepip, venv' 2>/dev/null || need_pkgs+=(python3-venv)
fi

# 2. libLLVM >= 17 (Dr.Jit 1.5 aborts on 14-16). Same search as ibl_dr.core.backend.
have_llvm() {
  # ibl_dr.core.backend needs only the standard library, so this runs before any install.
  "$PYTHON" -c 'import sys; sys.path.insert(0, "."); from ibl_dr.core.backend import find_libllvm
sys.exit(0 if find_libllvm() else 1)'
}
if [ -z "${DRJIT_LIBLLVM_PATH:-}" ] && ! have_llvm; then need_pkgs+=(libllvm19); fi

# 3. Headless OpenGL: libEGL + Mesa (llvmpipe). ldconfig lives in /sbin, off a user's PATH.
LDCONFIG="$(command -v ldconfig || echo /sbin/ldconfig)"
have_lib() { "$LDCONFIG" -p 2>/dev/null | grep -q "$1"; }
if ! have_lib 'libEGL.so.1'; then need_pkgs+=(libegl1); fi
if ! have_lib 'libEGL_mesa.so.0'; then need_pkgs+=(libegl-mesa0); fi
if ! have_lib 'libGL.so.1'; then need_pkgs+=(libgl1); fi
have_swrast=0
for f in /usr/lib/*/dri/swrast_dri.so /usr/lib/dri/swrast_dri.so; do
  [ -e "$f" ] && have_swrast=1
done
if [ "$have_swrast" -eq 0 ]; then need_pkgs+=(libgl1-mesa-dri); fi

# 4. Headless Chromium: the demo report's test loads report.html in it (tests/test_report.py).
if ! command -v chromium >/dev/null 2>&1 && ! command -v chromium-browser >/dev/null 2>&1; then
  need_pkgs+=(chromium)
fi

if [ "${#need_pkgs[@]}" -gt 0 ]; then
  say "installing system packages: ${need_pkgs[*]}"
  apt_install "${need_pkgs[@]}" || {
    say "could not install ${need_pkgs[*]} (need root or passwordless sudo)."
    say "ask an administrator for: apt-get install -y ${need_pkgs[*]}"; exit 1; }
fi

# 5. The virtual environment (re-installed when pyproject.toml changes).
stamp="$VENV/.ibl_dr-installed"
if [ ! -x "$VENV/bin/python" ]; then
  say "creating $VENV"
  "$PYTHON" -m venv "$VENV"
fi
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  say "installing ibl_dr and dependencies into $VENV"
  "$VENV/bin/python" -m pip install -q --upgrade pip
  "$VENV/bin/python" -m pip install -q -e ".[dev]"
  touch "$stamp"
fi
say "ready ($("$VENV/bin/python" -V), $("$VENV/bin/ibl-dr" env 2>/dev/null | grep -E '"variant"' | tr -d ' ,'))"
