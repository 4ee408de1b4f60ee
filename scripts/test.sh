#!/usr/bin/env bash
# README command 2: install, then run the test suite (default: everything but @slow).
# `bash scripts/test.sh --slow` runs only the heavy tests; extra args go to pytest.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/install.sh
bash scripts/install-browser.sh  # Chromium for the MLflow UI test, where it can be had (never fatal)
export MUJOCO_GL=${MUJOCO_GL:-egl}
# PostgreSQL is started by the machine; start it if it is down (tests use the real thing).
if ! pg_isready -h 127.0.0.1 -p 5432 -q 2>/dev/null; then
  command -v pg_ctlcluster >/dev/null && pg_ctlcluster --skip-systemctl-redirect "$(ls /etc/postgresql)" main start || true
fi
marker="not slow"
if [ "${1:-}" = "--slow" ]; then marker="slow"; shift; fi
exec .venv/bin/python -m pytest -m "$marker" "$@"
