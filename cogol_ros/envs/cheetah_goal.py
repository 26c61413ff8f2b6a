"""Cheetah-Goal: gymnasium's HalfCheetah follows a goal on the x axis that jumps in steps (MuJoCo).

The plant is the HalfCheetah-v5 model (`gymnasium/envs/mujoco/assets/half_cheetah.xml`, 5 MuJoCo steps
of 0.01 s per step) with its reset noise and control cost; the forward-velocity reward is replaced by
the distance to a goal x position. The goal is the situation: it is piecewise constant and, at each
step, jumps by z = delta metres with probability h (geometric segment lengths, so the goal process is
Markov in c alone). From the current goal the direction and the rate of the next jumps are unknown; a
policy has to infer them from the goal's history. Training patterns move backwards (delta < 0), test
patterns forwards (delta > 0), so generalizing means running in a direction never rewarded in training.

| space       | channels                                                   | notes                                   |
|-------------|------------------------------------------------------------|-----------------------------------------|
| state s     | rootx, rootz, rooty, bthigh, bshin, bfoot, fthigh, fshin,  | qpos (m, rad), rootx included because   |
|             | ffoot, then the same names + "_vel"                        | the reward needs it; qvel (m/s, rad/s)  |
| situation c | goal_x                                                     | goal x position (m)                     |
| action a    | bthigh, bshin, bfoot, fthigh, fshin, ffoot in [-1, 1]      | scaled by the motor gears (30-120 N m)  |
| z           | jump_size delta (m), jump_prob h (per step)                | train delta < 0, test delta > 0         |

Situation process: g_1 ~ U(-0.1, 0.1); g' = g + B (delta + sigma eps), B ~ Bernoulli(h), eps ~ N(0, 1),
sigma = jump_noise (0 by default). z sets: train {(-0.5, 0.05), (-1, 0.03), (-1.5, 0.04), (-2, 0.02)},
test the same patterns mirrored (delta > 0): mean goal speeds 0.5-1.2 m/s, 4-10 jumps per episode.
Reward r(s, a, c) = -|x - g| - 0.1 |a|^2 (x = rootx of s; info "distance", "ctrl_cost").
Initial state as HalfCheetah-v5: qpos0 + U(-0.1, 0.1) per coordinate, qvel ~ N(0, 0.1^2).
dt = 0.05 s, 200 steps per episode (10 s), never terminated (only truncated by the time limit).
"""
from __future__ import annotations

import copy
import warnings
from dataclasses import dataclass
from pathlib import Path

import gymnasium
import mujoco
import numpy as np

from cogol_ros.envs.adapters import EnvAdapter
from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess

XML_PATH = Path(gymnasium.__file__).parent / "envs" / "mujoco" / "assets" / "half_cheetah.xml"
FRAME_SKIP = 5


def state_names(model: mujoco.MjModel) -> tuple[str, ...]:
    """Names of qpos then qvel: the joint names, then the same with "_vel".

    Only for models whose joints all have one coordinate (slide and hinge), like HalfCheetah, so that
    joint i is qpos[i] and qvel[i].
    """
    one_dof = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))
    if model.nq != model.njnt or model.nv != model.njnt or any(int(t) not in one_dof for t in model.jnt_type):
        raise ValueError("state_names needs a model whose joints are all slide or hinge joints")
    joints = tuple(model.joint(i).name for i in range(model.njnt))
    return joints + tuple(f"{j}_vel" for j in joints)


def actuator_names(model: mujoco.MjModel) -> tuple[str, ...]:
    return tuple(model.actuator(i).name for i in range(model.nu))


def load_model(path: Path = XML_PATH) -> mujoco.MjModel:
    """Compile an MJCF file, turning MuJoCo's compiler warnings into Python warnings.

    MuJoCo's default handler appends warnings to MUJOCO_LOG.TXT in the working directory; gymnasium's
    half_cheetah.xml triggers one (its `settotalmass` is deprecated), so every process importing this
    module would write that file wherever it runs.
    """
    messages: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    finally:
        mujoco.set_mju_user_warning(previous)
    for message in messages:
        warnings.warn(f"MuJoCo ({Path(path).name}): {message}", DeprecationWarning, stacklevel=2)
    return model


# Compiled once; every batch gets its own copy (deepcopy is ~10x faster than compiling).
_MODEL = load_model()
DT = FRAME_SKIP * float(_MODEL.opt.timestep)
SPEC = CSMDPSpec(
    name="cheetah-goal",
    state_names=state_names(_MODEL),
    situation_names=("goal_x",),
    action_names=actuator_names(_MODEL),
    z_names=("jump_size", "jump_prob"),
    action_low=tuple(float(lo) for lo in _MODEL.actuator_ctrlrange[:, 0]),
    action_high=tuple(float(hi) for hi in _MODEL.actuator_ctrlrange[:, 1]),
    episode_length=200,
    z_sets={
        "train": ((-0.5, 0.05), (-1.0, 0.03), (-1.5, 0.04), (-2.0, 0.02)),
        "test": ((0.5, 0.05), (1.0, 0.03), (1.5, 0.04), (2.0, 0.02)),
        # a validation split of the training patterns (lab.reproduce.tuning): fit the three smaller
        # jumps, hold out the largest, as the test patterns leave the training patterns' direction
        "train_inner": ((-0.5, 0.05), (-1.0, 0.03), (-1.5, 0.04)),
        "val_extrap": ((-2.0, 0.02),),
    },
    dt=DT,
)
def goal_step(c: np.ndarray, nxt: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The goal's move over a transition (m; its jumps are what z sets)."""
    return {"step": nxt[:, 0] - c[:, 0]}


ADAPTER = EnvAdapter(state_kind="qpos_qvel", transition_quantities=goal_step)
"""The state travels as the model's joints (positions, then velocities), the action as its actuators; the relabel
check compares goal steps."""
ROOTX = SPEC.state_names.index("rootx")
"""Index of the root x position in the state (the reward's x)."""


@dataclass(frozen=True)
class CheetahGoalConfig:
    """Weights and noise scales of Cheetah-Goal (the defaults are HalfCheetah-v5's where it has them)."""

    ctrl_cost_weight: float = 0.1
    """Weight of the control cost |a|^2 in the reward."""
    reset_noise_scale: float = 0.1
    """Half-width of the uniform qpos noise and std of the normal qvel noise at reset."""
    goal_init_spread: float = 0.1
    """Half-width (m) of the uniform initial goal around x = 0."""
    jump_noise: float = 0.0
    """Std (m) of Gaussian noise added to each jump's size (0: every jump is exactly delta)."""

    def __post_init__(self):
        for name, value in vars(self).items():
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"CheetahGoalConfig.{name} must be finite and >= 0, got {value}")


def check_pattern(z: np.ndarray) -> np.ndarray:
    """z as (N, 2) rows (jump_size, jump_prob), with a finite size and a probability in [0, 1]."""
    z = np.asarray(z, dtype=np.float64)
    if z.ndim != 2 or z.shape[1] != 2:
        raise ValueError(f"goal pattern z must have shape (N, 2) (jump_size, jump_prob), got {z.shape}")
    if not np.all(np.isfinite(z[:, 0])) or not np.all((z[:, 1] >= 0) & (z[:, 1] <= 1)):
        raise ValueError(f"goal pattern z needs a finite jump_size and a jump_prob in [0, 1], got {z.tolist()}")
    return z


class GoalJumpProcess(SituationProcess):
    """A piecewise-constant goal: each step it jumps by delta (+ noise) with probability h, else stays."""

    names = SPEC.situation_names
    z_names = SPEC.z_names

    def __init__(self, init_spread: float = 0.1, jump_noise: float = 0.0):
        if not (init_spread >= 0 and jump_noise >= 0):
            raise ValueError(f"init_spread and jump_noise must be >= 0, got {init_spread}, {jump_noise}")
        self.init_spread, self.jump_noise = float(init_spread), float(jump_noise)

    def initial(self, z, rng):
        z = check_pattern(z)
        return rng.uniform(-self.init_spread, self.init_spread, size=(len(z), 1))

    def step(self, c, z, rng):
        z = check_pattern(z)
        jump = rng.random(len(z)) < z[:, 1]
        size = z[:, 0] if self.jump_noise == 0 else z[:, 0] + self.jump_noise * rng.standard_normal(len(z))
        return np.asarray(c, dtype=np.float64) + np.where(jump, size, 0.0)[:, None]


class CheetahGoalVec(BatchedCSMDP):
    """N HalfCheetahs following their own goals: one model copy per batch, one MjData per environment."""

    spec_ = SPEC

    def __init__(self, num_envs: int = 1, z=None, z_set: str = "train", autoreset: bool = True,
                 episode_length: int | None = None, config: CheetahGoalConfig | None = None):
        super().__init__(num_envs, z, z_set, autoreset, episode_length)
        self.config = config or CheetahGoalConfig()
        self.process = GoalJumpProcess(self.config.goal_init_spread, self.config.jump_noise)
        self.model = copy.deepcopy(_MODEL)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self._qpos = np.zeros((num_envs, self.model.nq))
        self._qvel = np.zeros((num_envs, self.model.nv))

    def _reset_plant(self, idx, rng):
        m, scale = self.model, self.config.reset_noise_scale
        qpos = m.qpos0 + rng.uniform(-scale, scale, size=(len(idx), m.nq))
        qvel = scale * rng.standard_normal((len(idx), m.nv))
        for k, i in enumerate(idx):
            d = self.datas[i]
            mujoco.mj_resetData(m, d)
            d.qpos[:], d.qvel[:] = qpos[k], qvel[k]
            mujoco.mj_forward(m, d)
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel

    def _plant_state(self):
        return np.concatenate([self._qpos, self._qvel], axis=1)

    def _plant_step(self, action, situation):
        distance = np.abs(self._qpos[:, ROOTX] - situation[:, 0])
        ctrl_cost = self.config.ctrl_cost_weight * np.sum(action ** 2, axis=-1)
        for i, d in enumerate(self.datas):
            d.ctrl[:] = action[i]
            mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
            self._qpos[i], self._qvel[i] = d.qpos, d.qvel
        terminated = np.zeros(self.num_envs, dtype=bool)
        return -distance - ctrl_cost, terminated, {"distance": distance, "ctrl_cost": ctrl_cost}


class CheetahGoalEnv(SingleCSMDPEnv):
    batched_cls = CheetahGoalVec
