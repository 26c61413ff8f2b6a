#!/usr/bin/env bash
# Set up (or reuse) .venv and run the main job: the demo of the node stack (tracking, then the warehouse:
# the inventory stack with the shipped COGOL checkpoint and with the EWMA rule on a replayed demand history).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/venv.sh"
cd "$root"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$root/out/ros_log}"
exec "$root/.venv/bin/cogol" demo "$@"
