"""cogol-ros core: Contextual Situational MDPs, the context VAE, belief-conditioned SAC and
off-dynamics learning (COGOL), free of ROS. Nodes in `sim_node` and `policy_node` adapt it."""
from cogol_ros import ament_env as _ament_env  # noqa: F401  (sets AMENT_PREFIX_PATH)

__version__ = "0.1.0"
