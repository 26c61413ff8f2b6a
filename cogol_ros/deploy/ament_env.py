"""Why `import cogol_ros` touches the process environment, and the one thing it changes there.

The ROS wheels install an ament prefix (`share/ament_index`, and this project's `lib/<pkg>/<exe>` node
executables) into the Python environment, but nothing sets AMENT_PREFIX_PATH, which ament_index look-ups need:
`cogol up` finds the node executables through it (`cogol_bringup.stack.executable`; without it, `python -m`),
the launch file's `Node` actions and `ros2 run` do too, and the node processes `cogol up` starts inherit it.
rclpy itself does not need it (it creates nodes and publishes without it; `get_package_prefix` raises).

So `import cogol_ros` prepends this interpreter's prefix to AMENT_PREFIX_PATH, only when that prefix is an ament
prefix (it has `share/ament_index`) and is not on the path yet, and changes nothing else in the environment
(tests/test_ament_env.py checks both). The `.pth` line scripts/venv.sh writes does the same when an interpreter
of `.venv` starts, for processes that never import cogol_ros.
"""
import os
import sys
from pathlib import Path


def ensure_ament_prefix(prefix: str = sys.prefix) -> str:
    """Prepend `prefix` to AMENT_PREFIX_PATH if it is an ament prefix not on it yet; returns the value ("" if unset)."""
    parts = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    if prefix not in parts and (Path(prefix) / "share" / "ament_index").is_dir():
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([prefix, *parts])
    return os.environ.get("AMENT_PREFIX_PATH", "")


ensure_ament_prefix()
