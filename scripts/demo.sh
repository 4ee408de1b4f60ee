#!/usr/bin/env bash
# README command 1: install, then run the embedded demo (SQLite, local Ray, local MLflow).
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
exec .venv/bin/hjepa demo "$@"
