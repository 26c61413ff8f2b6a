#!/usr/bin/env bash
# Create or reuse the repo-local virtual environment (.venv) and install the project into it,
# pinned by constraints.txt. Re-running is cheap: the install is skipped while the inputs are unchanged.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
py="${PYTHON:-python3.11}"
command -v "$py" >/dev/null 2>&1 || py=python3
if [ ! -x "$venv/bin/python" ]; then
  "$py" -m venv "$venv"
fi
stamp="$venv/.cogol-installed"
# A regular (not editable) install: only it puts the ROS package layout (ament index markers,
# share/<pkg>/package.xml, lib/<pkg>/ executables) into the prefix. So the stamp covers the sources too.
want="$(cd "$root" && find constraints.txt pyproject.toml setup.py scripts/venv.sh resource cogol_ros sim_node policy_node msgs_doc node_runtime cogol_bringup lab \
  -type f ! -name '*.pyc' ! -path '*/__pycache__/*' ! -path 'lab/results/*' -print0 | sort -z | xargs -0 sha256sum | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/constraints.txt" pip setuptools wheel
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/constraints.txt" "$root[dev]"
  # The ROS wheels install an ament prefix into the venv but nothing sets AMENT_PREFIX_PATH;
  # this .pth adds the venv's prefix for every interpreter started from it (ros2 run, ament_index).
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  # (inline, so that starting Python does not import the installed cogol_ros ahead of a checkout)
  echo "import os, sys; p = [x for x in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep) if x]; os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(p if sys.prefix in p else [sys.prefix] + p)" > "$site/cogol_ros_ament.pth"
  echo "$want" > "$stamp"
fi
