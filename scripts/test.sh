#!/usr/bin/env bash
# Set up (or reuse) .venv and run the whole test suite. Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/venv.sh"
cd "$root"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$(mktemp -d -t cogol-ros-log-XXXXXX)}"
exec "$root/.venv/bin/python" -m pytest "$@"
