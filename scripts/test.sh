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
# With a selection (a path or -k) pytest runs just that. The whole suite runs in two parts: the unit tests
# on both cores (pure computation, in-memory peers), then the integration tests one at a time (real flights
# on real sockets, each timed by the wall clock of a sped-up simulator: two side by side would starve each other).
for arg in "$@"; do
  case "$arg" in
    -q|-v|-x|-s|-ra|--durations=*) ;;
    *) exec "$PY" -m pytest "$@" ;;
  esac
done
status=0  # both parts run whatever the first found, so one run reports every failure
"$PY" -m pytest -n 2 tests/unit "$@" || status=$?
"$PY" -m pytest tests/integration "$@" || status=$?
exit "$status"
