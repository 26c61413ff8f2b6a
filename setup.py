"""ament_python-style install layout for pip.

pip ignores ament_python's setup.cfg (`script_dir=$base/lib/<pkg>`), so the ROS package layout that
`ros2 run` relies on is installed as data files: the ament index marker, `share/<pkg>/package.xml`
and one launcher per executable under `lib/<pkg>/`.
"""
from pathlib import Path

from setuptools import setup

ROS_PACKAGES = {
    "sim_node": ["sim_node", "situation_feed", "recorder", "kpi_node", "fleet_sim", "fleet_feed"],
    "policy_node": ["belief_node", "policy_node", "agent", "fleet_agent"],
    "cogol_bringup": [],  # the launch file only: `ros2 launch cogol_bringup cogol.launch.py`
}


def _data_files():
    files = []
    for pkg, exes in ROS_PACKAGES.items():
        files.append(("share/ament_index/resource_index/packages", [f"resource/{pkg}"]))
        files.append((f"share/{pkg}", [f"{pkg}/package.xml"]))
        launch = sorted(str(p) for p in Path(pkg, "launch").glob("*.py")) if Path(pkg, "launch").is_dir() else []
        if launch:
            files.append((f"share/{pkg}/launch", launch))
        if exes:
            files.append((f"lib/{pkg}", [f"{pkg}/bin/{exe}" for exe in exes if Path(pkg, "bin", exe).exists()]))
    return files


setup(data_files=_data_files())
