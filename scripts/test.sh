#!/usr/bin/env bash
# The test command of the README: installs what the tests need, then lint, types and the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! command -v mosquitto >/dev/null 2>&1 && [ ! -x /usr/sbin/mosquitto ]; then
  echo "installing mosquitto (MQTT broker for the ground-link tests)"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mosquitto >/dev/null
fi
"$PY" -m pip install -q --disable-pip-version-check '.[test]'
"$PY" -m ruff check .
"$PY" -m mypy
"$PY" -m pytest "$@"
