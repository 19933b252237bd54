#!/usr/bin/env bash
# Create .venv (if missing) and install the package with its test, report, control,
# web-test and sweep extras.
# Sourced by demo.sh and test.sh; needs only python3.
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip >/dev/null 2>&1 || true
.venv/bin/python -m pip install --quiet -e '.[test,report,control,web-test,sweep]' 2>&1 | grep -v "^WARNING: Location" || true
.venv/bin/python -c "import dectrig_net, zenoh, rerun" # fail loudly if the install did not take
