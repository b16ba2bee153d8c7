#!/usr/bin/env bash
# Sets up mjdrive in ./.venv on a fresh machine: Python venv, the CPU PyTorch wheel where this
# machine has it on disk (an unpinned torch would pull a CUDA build of several GB), then the
# package in editable mode with its test extras, Ray and MuJoCo Warp. Safe to re-run: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
  .venv/bin/python -m pip install -q --upgrade pip
fi
if ! .venv/bin/python -c "import torch" 2>/dev/null; then
  wheel=$(ls /opt/wheels/torch-2.13.0+cpu-*.whl 2>/dev/null | head -n 1 || true)
  if [ -n "$wheel" ]; then
    .venv/bin/python -m pip install -q "$wheel"
  else
    .venv/bin/python -m pip install -q "torch==2.13.0" --index-url https://download.pytorch.org/whl/cpu \
      || .venv/bin/python -m pip install -q "torch==2.13.0"
  fi
fi
.venv/bin/python -m pip install -q -e ".[dev,ray,warp]"  # the tests run real Ray and MuJoCo Warp (tests/actors, tests/sim)
# OSMesa is the fallback renderer; EGL (Mesa llvmpipe) is used when present.
if ! ldconfig -p 2>/dev/null | grep -q libEGL && ! ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  echo "setup: no EGL or OSMesa library found; installing libosmesa6" >&2
  (apt-get install -y -q libosmesa6 || sudo apt-get install -y -q libosmesa6) >/dev/null 2>&1 || \
    echo "setup: could not install libosmesa6; camera rendering will fail with a message naming the fix" >&2
fi
echo "setup: mjdrive $(.venv/bin/python -c 'import mjdrive; print(mjdrive.__version__)') ready in .venv (MUJOCO_GL=${MUJOCO_GL:-egl})"
