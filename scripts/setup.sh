#!/usr/bin/env bash
# Creates .venv (Python >= 3.11) with the pinned stack (constraints.txt) and this package.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
.venv/bin/python -m pip install --quiet -c constraints.txt -e '.[test]'
# Offscreen rendering (`sgawp render`, tests/test_render.py) needs EGL or OSMesa. Best
# effort and quiet: without root or apt the render tests skip and say why.
if ! ldconfig -p 2>/dev/null | grep -q -E "libEGL_mesa\.so|libOSMesa\.so"; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
      libegl1 libegl-mesa0 libgl1-mesa-dri libosmesa6) >/dev/null 2>&1 \
      || echo "setup: could not install EGL/OSMesa; the render tests will skip" >&2
  fi
fi
