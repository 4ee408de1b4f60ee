#!/usr/bin/env bash
# The browser the MLflow UI test drives (tests/e2e/test_mlflow_ui.py): Debian's Chromium, installed
# with apt where this runs as root and it is missing. Never fatal: without it that test is skipped
# and says why. HJEPA_NO_BROWSER=1 skips this step.
set -uo pipefail
[ "${HJEPA_NO_BROWSER:-0}" = "1" ] && exit 0
for name in chromium chromium-browser google-chrome google-chrome-stable; do
  command -v "$name" >/dev/null && exit 0
done
if [ "$(id -u)" != "0" ] || ! command -v apt-get >/dev/null; then
  echo "no Chromium (not root, or no apt-get): the MLflow UI test will be skipped"
  exit 0
fi
log=.venv/browser-install.log
echo "installing Debian's chromium for the MLflow UI test (log: $log) ..."
{ DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium ||
  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium; }; } >"$log" 2>&1 ||
  echo "chromium could not be installed (see $log): the MLflow UI test will be skipped"
exit 0
