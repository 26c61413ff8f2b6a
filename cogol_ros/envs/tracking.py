"""Tracking-1D: a robot with limited speed and acceleration chases a target around a circle (MuJoCo).

The robot is a hinge joint driven by a torque motor: the torque limit bounds its angular acceleration
(10 rad/s^2) and the joint damping bounds its speed (about 4 rad/s at full torque). The target's
position on the circle is the situation; it moves with angular velocity z (rad/s) plus noise, so
from the current c alone its velocity is unknown and a controller has to infer z from the history.

| space       | channels                                   | notes                                  |
|-------------|--------------------------------------------|----------------------------------------|
| state s     | robot_cos, robot_sin, robot_vel            | joint angle as (cos, sin), rad/s       |
| situation c | target_cos, target_sin                     | target on the unit circle              |
| action a    | torque in [-1, 1]                          | scaled by the motor gear (10 N m)      |
| z           | target_speed (rad/s)                       | train {0.5,1,2,2.5}, test {1.5,3,3.5}  |
|             |                                            | validation: train_inner {0.5,1,2}, val_extrap {2.5} |
|             |                                            | (the oracle's: test_inner {1.5,3}, test_val {3.5})  |

Situation process: theta' = theta + z dt + sigma sqrt(dt) eps, eps ~ N(0, 1), sigma = 0.05.
Reward r(s, a, c) = -|wrap(theta - phi)| - 0.01 a^2 (angular distance in rad, control cost).
dt = 0.05 s (5 MuJoCo steps of 0.01 s), 200 steps per episode (10 s).
"""
from __future__ import annotations

import numpy as np

from cogol_ros.envs.adapters import EnvAdapter
from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess

GEAR = 10.0
DAMPING = 2.5
FRAME_SKIP = 5
TIMESTEP = 0.01
DT = FRAME_SKIP * TIMESTEP
CTRL_COST = 0.01
TARGET_NOISE = 0.05

XML = f"""
<mujoco model="tracking1d">
  <option timestep="{TIMESTEP}" integrator="implicitfast" gravity="0 0 0"/>
  <worldbody>
    <light pos="0 0 3"/>
    <geom name="track" type="cylinder" size="1.02 0.005" rgba="0.8 0.8 0.8 1" contype="0" conaffinity="0"/>
    <body name="arm">
      <joint name="robot" type="hinge" axis="0 0 1" damping="{DAMPING}"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.5 0.5 1"/>
      <geom type="capsule" fromto="0 0 0.02 1 0 0.02" size="0.03" contype="0" conaffinity="0"/>
    </body>
    <body name="target" mocap="true" pos="1 0 0.05">
      <geom type="sphere" size="0.06" rgba="1 0.2 0.2 1" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="robot" gear="{GEAR}" ctrlrange="-1 1" ctrllimited="true"/>
  </actuator>
</mujoco>
"""

UNIT_CIRCLES = (("target_cos", "target_sin"),)
"""The target's position lies on the unit circle (checked on every loaded situation file, cogol_ros.data.checks)."""

SPEC = CSMDPSpec(
    name="tracking",
    state_names=("robot_cos", "robot_sin", "robot_vel"),
    situation_names=("target_cos", "target_sin"),
    action_names=("torque",),
    z_names=("target_speed",),
    action_low=(-1.0,),
    action_high=(1.0,),
    episode_length=200,
    z_sets={
        "train": ((0.5,), (1.0,), (2.0,), (2.5,)),
        "test": ((1.5,), (3.0,), (3.5,)),
        "test_interp": ((1.5,),),
        "test_extrap": ((3.0,), (3.5,)),
        # a validation split of the training z, for choosing a protocol without the test z: train on the
        # inner three, validate extrapolation on the highest (lab/scripts/tracking_check.py --holdout)
        "train_inner": ((0.5,), (1.0,), (2.0,)),
        "val_extrap": ((2.5,),),
        # the same split of the oracle's own z (it trains on the test z): fit the inner two, hold out the
        # highest (lab.reproduce.tuning: every algorithm is tuned on a held-out z of its own set)
        "test_inner": ((1.5,), (3.0,)),
        "test_val": ((3.5,),),
    },
    dt=DT,
)
def wrap(angle: np.ndarray) -> np.ndarray:
    """Angle into [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2 * np.pi) - np.pi


def target_speed(c: np.ndarray, nxt: np.ndarray, dt: float) -> dict[str, np.ndarray]:
    """The target's speed over a transition (wrapped angle step over dt): what z is."""
    return {"speed": wrap(np.arctan2(nxt[:, 1], nxt[:, 0]) - np.arctan2(c[:, 1], c[:, 0])) / dt}


ADAPTER = EnvAdapter(state_kind="angle", joints=("robot",), action_joints=("robot",),
                     report_section="cogol_ros.deploy.report_sections:TrackingSection",
                     demo="cogol_bringup.demo:tracking_demo", transition_quantities=target_speed)
"""The robot is one hinge joint "robot" in messages (state: its angle and velocity; action: its torque); the
report draws target and robot angles and the belief; `cogol demo` runs an unseen target speed; the relabel check
compares target speeds."""


class TargetOnCircle(SituationProcess):
    """Target angle theta advancing at z rad/s with Gaussian noise; c = (cos theta, sin theta)."""

    names = SPEC.situation_names
    z_names = SPEC.z_names

    def __init__(self, dt: float = DT, noise: float = TARGET_NOISE):
        self.dt, self.noise = dt, noise

    @staticmethod
    def angle(c: np.ndarray) -> np.ndarray:
        return np.arctan2(c[..., 1], c[..., 0])

    def initial(self, z, rng):
        theta = rng.uniform(-np.pi, np.pi, size=len(z))
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)

    def step(self, c, z, rng):
        theta = self.angle(c) + z[:, 0] * self.dt + self.noise * np.sqrt(self.dt) * rng.standard_normal(len(c))
        return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


class Tracking1DVec(BatchedCSMDP):
    spec_ = SPEC

    def __init__(self, num_envs: int = 1, z=None, z_set: str = "train", autoreset: bool = True,
                 episode_length: int | None = None):
        import mujoco  # here: the spec and the adapter (a layout, a launcher's check) need no physics

        self.process = TargetOnCircle()
        self.model = mujoco.MjModel.from_xml_string(XML)
        self.datas = [mujoco.MjData(self.model) for _ in range(num_envs)]
        self._qpos = np.zeros(num_envs)
        self._qvel = np.zeros(num_envs)
        super().__init__(num_envs, z, z_set, autoreset, episode_length)

    def _reset_plant(self, idx, rng):
        import mujoco

        for i, phi in zip(idx, rng.uniform(-np.pi, np.pi, size=len(idx))):
            d = self.datas[i]
            mujoco.mj_resetData(self.model, d)
            d.qpos[0] = phi
            mujoco.mj_forward(self.model, d)
            self._qpos[i], self._qvel[i] = d.qpos[0], d.qvel[0]

    def _plant_state(self):
        return np.stack([np.cos(self._qpos), np.sin(self._qpos), self._qvel], axis=-1)

    def _plant_step(self, action, situation):
        import mujoco

        theta = TargetOnCircle.angle(situation)
        distance = np.abs(wrap(theta - self._qpos))
        ctrl_cost = CTRL_COST * np.sum(action ** 2, axis=-1)
        for i, d in enumerate(self.datas):
            d.ctrl[0] = action[i, 0]
            d.mocap_pos[0, :2] = situation[i]
            mujoco.mj_step(self.model, d, nstep=FRAME_SKIP)
            self._qpos[i], self._qvel[i] = d.qpos[0], d.qvel[0]
        terminated = np.zeros(self.num_envs, dtype=bool)
        return -distance - ctrl_cost, terminated, {"distance": distance, "ctrl_cost": ctrl_cost}


class Tracking1DEnv(SingleCSMDPEnv):
    batched_cls = Tracking1DVec


def pd_controller(state: np.ndarray, situation: np.ndarray, z_hat: np.ndarray,
                  kp: float = 6.0, kd: float = 1.5) -> np.ndarray:
    """A PD tracker with velocity feed-forward z_hat: the reference for "a controller told z".

    With z_hat the true target speed it cancels the damping at that speed; with z_hat = 0 it is the
    same controller seeing only the current c. Batched: (N, 3), (N, 2), (N,) -> (N, 1).
    """
    phi = np.arctan2(state[:, 1], state[:, 0])
    err = wrap(TargetOnCircle.angle(situation) - phi)
    torque = DAMPING * z_hat + kp * err + kd * (z_hat - state[:, 2])
    return np.clip(torque / GEAR, -1.0, 1.0)[:, None]
