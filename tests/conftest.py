"""Shared test set-up: ROS logs go to a temporary folder, torch uses one thread per test process."""
import os
import tempfile

os.environ.setdefault("ROS_LOG_DIR", tempfile.mkdtemp(prefix="cogol-ros-log-"))

try:
    import torch

    torch.set_num_threads(1)
except ImportError:  # pragma: no cover - torch is a hard dependency
    pass
