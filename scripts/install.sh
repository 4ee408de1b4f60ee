#!/usr/bin/env bash
# Idempotent set-up: a .venv in the repo with the pinned CPU torch first (so no CUDA build is
# ever pulled), then the project and its exact transitive pins from constraints.txt.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3.11}
command -v "$PY" >/dev/null || PY=python3
[ -x .venv/bin/python ] || "$PY" -m venv .venv
stamp=.venv/.installed-$(cat pyproject.toml constraints.txt | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ]; then
  log=.venv/install.log
  echo "installing into .venv (log: $log) ..."
  { .venv/bin/pip install --upgrade "pip>=24" &&
    .venv/bin/pip install "torch==2.13.0" &&
    .venv/bin/pip install -c constraints.txt -e ".[dev]"; } >"$log" 2>&1 || { tail -30 "$log"; exit 1; }
  .venv/bin/python -c "import torch, mujoco, ray, mlflow, fastapi" # fail loudly if the install did not take
  rm -f .venv/.installed-*; touch "$stamp"
fi
