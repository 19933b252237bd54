#!/usr/bin/env bash
# The main job: the batch reactor on the networked testbed (virtual time),
# with its summary table and a Rerun recording under runs/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup-env.sh
exec .venv/bin/dectrig run batch-reactor "$@"
