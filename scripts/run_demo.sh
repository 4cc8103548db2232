#!/usr/bin/env bash
# The main job: set up (idempotent), then build and score the demo farm's scene graph
# (scripts/run_demo.py; its options pass through, e.g. --depth sgbm).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck source=scripts/setup.sh
. "$ROOT/scripts/setup.sh"
exec python "$ROOT/scripts/run_demo.py" "$@"
