#!/usr/bin/env bash
# The test command of the README: installs what the tests need, then lint, types and the whole suite.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
# System packages the tests need: mosquitto (a real MQTT broker) and openssl (TLS test certificates).
missing=""
command -v mosquitto >/dev/null 2>&1 || [ -x /usr/sbin/mosquitto ] || missing="$missing mosquitto"
command -v openssl >/dev/null 2>&1 || missing="$missing openssl"
if [ -n "$missing" ]; then
  echo "installing:$missing"
  if [ "$(id -u)" -eq 0 ]; then SUDO=""; else SUDO="sudo"; fi
  $SUDO apt-get update -qq
  # shellcheck disable=SC2086
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq $missing >/dev/null
fi
"$PY" -m pip install -q --disable-pip-version-check '.[test]'
"$PY" -m ruff check .
"$PY" -m mypy
"$PY" -m pytest "$@"
