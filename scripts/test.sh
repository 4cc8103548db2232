#!/usr/bin/env bash
# The test command: set up (idempotent), lint, run the whole test suite on real rclpy over DDS on
# loopback (private ROS_DOMAIN_ID, set by test/conftest.py), real bags and real data.
# Extra arguments go to pytest, e.g. `scripts/test.sh -k coral`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
# The training scripts are tested for a few steps, so the test set-up includes the [train] extra.
export OSIRIS_TRAIN=1
# shellcheck source=scripts/setup.sh
. "$ROOT/scripts/setup.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST

echo "test: ruff"
ruff check .

echo "test: pytest"
set +e
python -m pytest "$@"
status=$?
set -e
if [ "$status" -eq 5 ]; then
  echo "test: FAILED: pytest collected no tests" >&2
  exit 1
fi
exit "$status"
