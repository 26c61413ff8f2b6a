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
want="$(cat "$root/constraints.txt" "$root/pyproject.toml" "$root/setup.py" | sha256sum | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/constraints.txt" pip setuptools wheel
  "$venv/bin/python" -m pip install -q --disable-pip-version-check -c "$root/constraints.txt" -e "$root[dev]"
  # The ROS wheels install an ament prefix into the venv but nothing sets AMENT_PREFIX_PATH;
  # this .pth adds the venv's prefix for every interpreter started from it (ros2 run, ament_index).
  site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
  echo "import cogol_ros.ament_env" > "$site/cogol_ros_ament.pth"
  echo "$want" > "$stamp"
fi
