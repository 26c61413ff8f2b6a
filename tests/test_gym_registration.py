"""`import cogol_ros` registers the environment ids with gymnasium, in a fresh interpreter, without
importing MuJoCo or torch; `gym.make` gives its usual wrappers, and an injected situation source works
through them."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
IDS = ("cogol/Tracking1D-v0", "cogol/CheetahGoal-v0", "cogol/Inventory-v0")


def fresh_python(code: str) -> subprocess.CompletedProcess:
    """`python -c code` in a new interpreter on this working tree."""
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=120)


def test_the_readme_example_runs_in_a_fresh_interpreter():
    readme = (REPO / "README.md").read_text()
    environments = readme.split("## Environments", 1)[1].split("\n## ", 1)[0]
    commands = re.findall(r'python -c "([^"]*)"', environments)
    assert commands == ["import gymnasium as gym, cogol_ros; gym.make('cogol/Tracking1D-v0')"]
    proc = fresh_python(commands[0])
    assert proc.returncode == 0, proc.stderr


def test_import_cogol_ros_registers_every_id_lazily():
    proc = fresh_python(f"""
import json, sys
import gymnasium as gym
before = [i in gym.registry for i in {IDS!r}]
import cogol_ros
after = [i in gym.registry for i in {IDS!r}]
heavy = sorted(m for m in ("mujoco", "torch", "cogol_ros.envs.tracking", "cogol_ros.envs.cheetah_goal",
                           "cogol_ros.envs.inventory") if m in sys.modules)
specs = {{i: [gym.spec(i).entry_point, gym.spec(i).vector_entry_point] for i in {IDS!r}}}
cogol_ros.envs.register()  # again: idempotent, the same specs
same = all(gym.spec(i).entry_point == specs[i][0] for i in {IDS!r})
print(json.dumps({{"before": before, "after": after, "heavy": heavy, "specs": specs, "same": same}}))
""")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["before"] == [False] * 3 and out["after"] == [True] * 3
    assert out["heavy"] == [], "import cogol_ros must not import env modules, MuJoCo or torch"
    assert out["same"]
    assert out["specs"]["cogol/Tracking1D-v0"] == ["cogol_ros.envs.tracking:Tracking1DEnv",
                                                   "cogol_ros.envs.tracking:Tracking1DVec"]


@pytest.mark.parametrize("env_id", IDS)
def test_gym_make_wraps_and_a_replayed_source_drives_the_wrapped_env(env_id):
    """Every id made in a fresh interpreter after `import cogol_ros`: the wrappers of gym.make, one
    episode step on the external-feed path (the first two replayed situations), and make_vec."""
    proc = fresh_python(f"""
import json
import numpy as np
import gymnasium as gym, cogol_ros
from cogol_ros.envs import ReplaySource
env = gym.make({env_id!r})
wrappers, e = [], env
while isinstance(e, gym.Wrapper):
    wrappers.append(type(e).__name__)
    e = e.env
seq = np.arange(3.0 * env.observation_space["situation"].shape[0]).reshape(3, -1) + 0.5
obs, info = env.reset(seed=0, options={{"situation_source": ReplaySource(seq)}})
seen = [obs["situation"].tolist()]
obs, r, term, trunc, info = env.step(env.action_space.sample())
seen.append(obs["situation"].tolist())
vec = gym.make_vec({env_id!r}, num_envs=2, vectorization_mode="vector_entry_point")
vobs, _ = vec.reset(seed=0)
print(json.dumps({{"wrappers": wrappers, "base": type(e).__name__, "seen": seen, "expected": seq[:2].tolist(),
                  "reward": float(r), "vec": [type(vec.unwrapped).__name__, list(vobs["state"].shape)]}}))
""")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["wrappers"] == ["OrderEnforcing", "PassiveEnvChecker"]
    assert out["base"].endswith("Env")
    assert out["seen"] == out["expected"]
    assert out["vec"][0].endswith("Vec") and out["vec"][1][0] == 2
