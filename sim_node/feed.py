"""What a situation feed publishes, without ROS: its configuration and the stream of values.

The feed node (`sim_node.situation_feed`) only publishes what these give and restarts the stream at
each episode end; the sim takes the values in through `sim_node.loop.SituationQueue`.

* `FeedConfig`: the feed node's parameters (source, pace, form, ...), checked.
* `SituationStream`: a replayed sequence (file or bag) or a situation process, one value per `next()`.
* `make_stream`: the stream a `FeedConfig` describes.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cogol_ros.envs import SituationProcess, get_spec, resolve_env, situation_process
from sim_node.loop import episode_z_index, parse_json_object


class SituationStream:
    """The values a situation feed publishes, one `next()` at a time; `restart()` starts a new sequence.

    From an array (a replayed sequence of a file or bag): c_1..c_T, then again from c_1 if `loop`, else
    None. From a process: c_1 ~ initial(z), then c_{t+1} ~ p_z(. | c_t), forever, from `rng`.
    """

    def __init__(self, values: np.ndarray | None = None, loop: bool = False, process: SituationProcess | None = None,
                 z: np.ndarray | None = None, rng: np.random.Generator | None = None):
        if (values is None) == (process is None):
            raise ValueError("a SituationStream needs exactly one of values or process")
        if values is not None:
            values = np.asarray(values, dtype=np.float64)
            if values.ndim != 2 or values.shape[0] == 0 or not np.all(np.isfinite(values)):
                raise ValueError(f"stream values must be a non-empty finite (T, dc) array, got shape {values.shape}")
        if process is not None and (z is None or rng is None):
            raise ValueError("a process stream needs z and a numpy Generator")
        self.values, self.loop, self.process, self.rng = values, loop, process, rng
        self.z = None if z is None else np.asarray(z, dtype=np.float64).reshape(1, -1)
        self._t = 0
        self._c: np.ndarray | None = None

    def restart(self) -> None:
        self._t, self._c = 0, None

    def next(self) -> np.ndarray | None:
        if self.process is not None:
            self._c = self.process.initial(self.z, self.rng) if self._c is None \
                else self.process.step(self._c, self.z, self.rng)
            return self._c[0].copy()
        if self._t >= len(self.values):
            if not self.loop:
                return None
            self._t = 0
        self._t += 1
        return self.values[self._t - 1].copy()


@dataclass(frozen=True)
class FeedConfig:
    """What the feed publishes and when; the node's parameters of the same names (descriptions: these docstrings)."""

    source: str = "process"
    """"process" (the env's situation process), "file" (.npz/.csv via cogol_ros.data) or "bag"."""
    env: str = "tracking"
    """Short environment name (cogol_ros.envs.ENVS)."""
    z: tuple[float, ...] = ()
    """z of the process; empty: row `episode_z_index(M, seed)` of `z_set`."""
    z_set: str = "test"
    """The env's z set that an empty `z` draws from."""
    seed: int = 0
    """Seed of the process's generator."""
    file: str = ""
    """Situation file (.npz or .csv) to replay with source "file"."""
    sequence: int = 0
    """Which sequence of the file or bag to replay."""
    bag: str = ""
    """rosbag2 folder to replay with source "bag"."""
    topic: str = "situation"
    """Topic of the bag whose situations are replayed (one sequence per recorded episode)."""
    complete_only: bool = False
    """Replay only episodes the bag holds whole (a recording started or stopped mid-episode)."""
    rate: float = 0.0
    """Values per second with pace "rate"; 0 means 1/dt of the env."""
    form: str = "stamped"
    """"stamped" (situation_in, JointState) or "raw" (situation_in_raw, Float64MultiArray)."""
    loop: bool = False
    """Replay again from c_1 when the sequence ends (otherwise the feed exits)."""
    pace: str = "rate"
    """"rate" (a timer) or "state" (on demand: one value per sim state, a fresh sequence per episode)."""
    start_timeout: float = 0.0
    """Seconds to wait for the sim to subscribe before publishing anyway; 0 waits for ever (a value
    published before the sim listens would be lost)."""
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    """Constructor arguments of the env, a JSON object."""

    RANGES = {"seed": (0, 2**62), "sequence": (0, 2**62), "rate": (0.0, 1e6), "start_timeout": (0.0, 1e9)}

    def __post_init__(self):
        env, env_kwargs = resolve_env(self.env, self.env_kwargs)  # the old spelling: inventory, model=lost_sales
        object.__setattr__(self, "env", env)
        object.__setattr__(self, "env_kwargs", env_kwargs)
        for name, allowed in (("source", ("process", "file", "bag")), ("form", ("stamped", "raw")),
                              ("pace", ("rate", "state"))):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if self.source == "file" and not self.file:
            raise ValueError("source:=file needs file:=<path.npz|path.csv>")
        if self.source == "bag" and not self.bag:
            raise ValueError("source:=bag needs bag:=<rosbag2 folder>")
        if self.seed < 0 or self.sequence < 0 or not np.isfinite(self.rate) or self.rate < 0 \
                or not np.isfinite(self.start_timeout) or self.start_timeout < 0:
            raise ValueError("seed and sequence must be >= 0, rate and start_timeout finite and >= 0")
        object.__setattr__(self, "z", tuple(float(v) for v in self.z))

    @classmethod
    def from_params(cls, params: dict[str, Any]) -> FeedConfig:
        p = dict(params)
        p["env_kwargs"] = parse_json_object(p.get("env_kwargs"), "env_kwargs")
        z = p.get("z")
        p["z"] = () if z is None else (z,) if isinstance(z, (int, float, str)) else tuple(z)  # list, array("d")
        for name in ("rate", "start_timeout"):
            if name in p:
                p[name] = float(p[name])
        return cls(**p)


def replay_sequence(data: Any, names: tuple[str, ...], index: int) -> np.ndarray:
    """Sequence `index` of SituationData (or an (M, T, dc) / (T, dc) array) in the env's channel order."""
    if hasattr(data, "sequences"):
        found = tuple(data.channel_names)
        if set(found) != set(names):
            raise ValueError(f"replay channels {found} do not match the env's {names}")
        seqs = data.sequences[:, :, [found.index(n) for n in names]]
    else:
        seqs = np.asarray(data, dtype=np.float64)
        seqs = seqs[None] if seqs.ndim == 2 else seqs
    if not 0 <= index < len(seqs):
        raise ValueError(f"sequence {index} out of range: the replay has {len(seqs)} sequences")
    return seqs[index]


def make_stream(cfg: FeedConfig) -> SituationStream:
    spec = get_spec(cfg.env, **cfg.env_kwargs)
    if cfg.source == "process":
        pool = np.asarray([cfg.z]) if cfg.z else spec.z_set(cfg.z_set)
        z = pool[0 if cfg.z else episode_z_index(len(pool), cfg.seed)]
        return SituationStream(process=situation_process(cfg.env, **cfg.env_kwargs), z=z,
                               rng=np.random.default_rng(cfg.seed))
    if cfg.source == "file":
        from cogol_ros.data import load

        data = load(cfg.file, expected_channels=spec.situation_names)
    else:
        from cogol_ros.deploy.bag import read_situations

        data = read_situations(cfg.bag, cfg.topic, env=cfg.env, env_kwargs=cfg.env_kwargs,
                               complete_only=cfg.complete_only)
    return SituationStream(values=replay_sequence(data, spec.situation_names, cfg.sequence), loop=cfg.loop)
