"""cogol-ros core: Contextual Situational MDPs, the context VAE, belief-conditioned SAC and
off-dynamics learning (COGOL), free of ROS. Nodes in `sim_node` and `policy_node` adapt it.

`import cogol_ros` registers the environments with gymnasium:
`python -c "import gymnasium as gym, cogol_ros; gym.make('cogol/Tracking1D-v0')"`."""
from pathlib import Path as _Path

from cogol_ros.deploy import ament_env as _ament_env  # noqa: F401  (AMENT_PREFIX_PATH only; why: its docstring)
from cogol_ros import envs as _envs  # noqa: F401  (registers the gymnasium ids; imports no env module)

__version__ = "0.1.0"

ASSETS = _Path(__file__).resolve().parent / "assets"
"""The files the library ships: the demo's checkpoints, rule files and demand export (docs/checkpoints.md)."""
