"""The CS-MDP environments, registered with gymnasium.

Short names (used by the CLI, checkpoints and nodes) map to gymnasium ids:
`tracking` -> `cogol/Tracking1D-v0`, `cheetah-goal` -> `cogol/CheetahGoal-v0`,
`inventory` -> `cogol/Inventory-v0` (the seasonal warehouse), `lost_sales` -> `cogol/LostSales-v0` (the literature's
standard lost-sales problem). `gymnasium.make(id)` gives one environment,
`gymnasium.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point")` the batched one.
`import cogol_ros` registers the ids (entry-point strings: no environment module, MuJoCo or torch is
imported until an id is made), as plugin packages such as gymnasium_robotics do. Nor gymnasium itself: this
module imports it only when it is already imported, or once something imports it later (a one-shot import
hook registers the ids right after gymnasium's own import), so a process that never touches an env (a belief
or policy node on an export) pays for neither. The CS-MDP classes this module re-exports from `csmdp`
(`BatchedCSMDP`, `ReplaySource`, ...) are imported on first use of the name.

Situations from outside (a ROS feed, a replayed recording) reach an environment through an injected
`SituationSource` (`reset(options={"situation_source": ...})`), so `step(action)` keeps gymnasium's
signature and the wrappers `gymnasium.make` adds work on that path too.

A new env: its module (spec, situation process, plant, `ADAPTER`) and one `register_env` line here.

Files written before lost sales was its own env name it as env "inventory" with env_kwargs {"model": "lost_sales"}
(checkpoints, rule files, bags, command lines): `resolve_env` turns that spelling into ("lost_sales", {...}), once,
for every loader; the look-ups here (`get_spec`, `make_vec`, `make`, `adapter`) take it too.
"""
from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
import warnings
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, NamedTuple

from cogol_ros.envs.adapters import EnvAdapter

if TYPE_CHECKING:
    from cogol_ros.envs.csmdp import BatchedCSMDP, CSMDPSpec, SingleCSMDPEnv, SituationProcess

_CSMDP = ("BatchedCSMDP", "CSMDPSpec", "FeedSource", "ReplaySource", "SingleCSMDPEnv", "SituationProcess",
          "SituationSource")
"""Names of `csmdp` this package re-exports, imported on first use: csmdp imports gymnasium."""


def __getattr__(name: str) -> Any:
    if name in _CSMDP:
        value = getattr(importlib.import_module("cogol_ros.envs.csmdp"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class EnvEntry(NamedTuple):
    """Where a registered env lives; its module defines the spec (`SPEC` or `make_spec`), the two classes and
    the `ADAPTER` (`cogol_ros.envs.adapters.EnvAdapter`)."""

    gym_id: str
    module: str
    single: str
    """Name of the single-env class (gymnasium Env) in `module`."""
    vec: str
    """Name of the batched class (gymnasium VectorEnv) in `module`."""


ENVS: dict[str, EnvEntry] = {}
"""Short name (CLI, checkpoints, nodes) -> its entry, in registration order."""


def register_env(name: str, entry: EnvEntry) -> None:
    """Make `name` an env everywhere (CLI choices, nodes, contract, report) and its gym id gymnasium's;
    nothing is imported until the env is made or its adapter asked for."""
    if not isinstance(entry, EnvEntry):
        raise TypeError(f"register_env({name!r}): entry must be an EnvEntry, got {type(entry).__name__}")
    if name in ENVS and ENVS[name] != entry:
        raise ValueError(f"environment {name!r} is already registered as {ENVS[name]}")
    ENVS[name] = entry
    if "gymnasium" in sys.modules:  # else the import hook registers it once gymnasium is imported
        _register_with_gymnasium(entry)


def _register_with_gymnasium(entry: EnvEntry) -> None:
    import gymnasium as gym

    if entry.gym_id not in gym.registry:
        gym.register(id=entry.gym_id, entry_point=f"{entry.module}:{entry.single}",
                     vector_entry_point=f"{entry.module}:{entry.vec}")


def register() -> None:
    """Register every id with gymnasium, importing it (idempotent: ids already registered are left as they are)."""
    for name, entry in ENVS.items():
        register_env(name, entry)
        _register_with_gymnasium(entry)


class _AfterImport:
    """A one-shot meta path finder: once `module` is imported (by anyone), `then()` runs. It finds the module
    with the finders after it, and runs `then` right after the module's own code, inside the same import."""

    def __init__(self, module: str, then):
        self.module, self.then = module, then

    def find_spec(self, fullname, path=None, target=None):
        if fullname != self.module:
            return None
        sys.meta_path.remove(self)  # one shot, and the look-up below does not come back here
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        loader, exec_module = spec.loader, spec.loader.exec_module

        def exec_then(module):
            try:
                exec_module(module)
            finally:
                del loader.exec_module  # the loader's own method again
            self.then()

        loader.exec_module = exec_then
        return spec


def _when_gymnasium_is_imported() -> None:
    """Register the ids once gymnasium is imported (`register_env` already did if it is)."""
    if "gymnasium" not in sys.modules and not any(isinstance(f, _AfterImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _AfterImport("gymnasium", register))


register_env("tracking", EnvEntry("cogol/Tracking1D-v0", "cogol_ros.envs.tracking", "Tracking1DEnv", "Tracking1DVec"))
register_env("cheetah-goal", EnvEntry("cogol/CheetahGoal-v0", "cogol_ros.envs.cheetah_goal", "CheetahGoalEnv",
                                      "CheetahGoalVec"))
register_env("inventory", EnvEntry("cogol/Inventory-v0", "cogol_ros.envs.inventory", "InventoryEnv", "InventoryVec"))
register_env("lost_sales", EnvEntry("cogol/LostSales-v0", "cogol_ros.envs.lost_sales_env", "LostSalesEnv",
                                    "LostSalesVec"))
_when_gymnasium_is_imported()


OLD_MODELS = {"seasonal": "inventory", "lost_sales": "lost_sales"}
"""The env kwarg `model` of files written before lost sales was its own env -> the env it names."""
_warned: set[str] = set()
"""The old spellings already warned of in this process (one warning each)."""


def resolve_env(name: str, env_kwargs: Mapping[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
    """The registered env and its kwargs that (name, env_kwargs) mean: the old spelling env "inventory" with
    env_kwargs {"model": "lost_sales", ...} is ("lost_sales", {...}) and {"model": "seasonal", ...} is
    ("inventory", {...}), with a FutureWarning once per process; anything else comes back as it is (the kwargs a
    copy). The one place the old spelling is read: checkpoints, exports, rule files, bags, situation files, the nodes'
    env parameters, the stack, training and the CLI all go through it (`resolve_meta`, `resolve_recorded_env`,
    `resolve_asked_env`)."""
    kwargs = dict(env_kwargs or {})
    if "model" not in kwargs or name not in ("inventory", "lost_sales"):
        return name, kwargs
    model = kwargs.pop("model")
    target = OLD_MODELS.get(model) if isinstance(model, str) else None
    if target is None:
        raise ValueError(f"{name}: env kwarg model={model!r} is not an env; the envs are "
                         f"{', '.join(ENVS)} (the old model=seasonal is inventory, model=lost_sales is lost_sales)")
    if name == "lost_sales" and target != "lost_sales":
        raise ValueError(f"lost_sales: env kwarg model={model!r} names the {target} env; give env {target} instead")
    if f"{name}:{model}" not in _warned:
        _warned.add(f"{name}:{model}")
        warnings.warn(f"env {name!r} with env_kwargs model={model!r} is the old spelling of env {target!r} (its own "
                      f"env now): read as env {target!r} without model", FutureWarning, stacklevel=3)
    return target, kwargs


def resolve_recorded_env(name: str | None, situation_names) -> str | None:
    """The env of a file that keeps an env's name but not its kwargs (a situation .npz): one written before lost
    sales was its own env says "inventory" over the lost_sales env's channels, and means lost_sales (with the
    warning of `resolve_env`); anything else as it is."""
    if name != "inventory" or adapter("lost_sales").kwargs_from_names(None, tuple(situation_names), None) is None:
        return name
    return resolve_env(name, {"model": "lost_sales"})[0]


def resolve_asked_env(asked: str, file_env: str) -> str:
    """The env that a command line's `--env` (`cogol eval`, the launch file's `env:=`) names for a file of `file_env`:
    before lost sales was its own env, `inventory` named it too, so inventory asked of a lost_sales file is lost_sales
    (with the warning of `resolve_env`); anything else as it is."""
    if asked == "inventory" and file_env == "lost_sales":
        return resolve_env(asked, {"model": "lost_sales"})[0]
    return asked


def resolve_meta(meta: Mapping[str, Any]) -> dict[str, Any]:
    """A file's description (a checkpoint's header, an export's) with its "env" and "env_kwargs" read through
    `resolve_env` (a copy; a meta without them as it is)."""
    meta = dict(meta)
    if isinstance(meta.get("env"), str) and isinstance(meta.get("env_kwargs"), Mapping):
        meta["env"], meta["env_kwargs"] = resolve_env(meta["env"], meta["env_kwargs"])
    return meta


def _module(name: str):
    if name not in ENVS:
        raise KeyError(f"unknown environment {name!r}; known: {', '.join(ENVS)}")
    return importlib.import_module(ENVS[name].module)


def check_kwargs(name: str, fn, kwargs: Mapping[str, Any], skip: tuple[str, ...] = ()) -> None:
    """One clear error for an env kwarg that `fn` (the env's spec function or class) does not take (a wrong
    --env-arg name), listing the valid ones (less `skip`, those the caller sets itself)."""
    params = inspect.signature(fn).parameters.values()
    if any(p.kind == p.VAR_KEYWORD for p in params):
        return
    names = [p.name for p in params
             if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in ("self", *skip)]
    unknown = sorted(set(kwargs) - set(names))
    if unknown:
        raise ValueError(f"{name}: unknown env kwarg(s) {', '.join(unknown)}; valid: {', '.join(names)}")


def adapter(name: str, **env_kwargs) -> EnvAdapter:
    """The env's `EnvAdapter` (its module's `ADAPTER`; an env_kwargs' old `model` names the env: `resolve_env`).
    A module without one is a plain env: named vectors in messages, nothing beyond the loop's topics."""
    name, _ = resolve_env(name, env_kwargs)
    found = getattr(_module(name), "ADAPTER", PLAIN)
    if not isinstance(found, EnvAdapter):
        raise TypeError(f"environment {name!r}: {ENVS[name].module} gives a {type(found).__name__}, "
                        "not an EnvAdapter")
    return found


PLAIN = EnvAdapter()
"""The adapter of an env module that defines none."""


def get_spec(name: str, **kwargs) -> CSMDPSpec:
    """The CSMDPSpec of an environment (some, like inventory, depend on constructor kwargs)."""
    name, kwargs = resolve_env(name, kwargs)
    mod = _module(name)
    if not hasattr(mod, "make_spec"):
        return mod.SPEC
    check_kwargs(name, mod.make_spec, kwargs)
    return mod.make_spec(**kwargs)


def make_vec(name: str, num_envs: int = 1, **kwargs) -> BatchedCSMDP:
    """N environments stepped as one batch (same-step autoreset)."""
    name, kwargs = resolve_env(name, kwargs)
    cls = getattr(_module(name), ENVS[name].vec)
    check_kwargs(name, cls.__init__, kwargs, skip=("num_envs",))
    return cls(num_envs=num_envs, **kwargs)


def make(name: str, **kwargs) -> SingleCSMDPEnv:
    """One environment with the gymnasium Env API."""
    name, kwargs = resolve_env(name, kwargs)
    return getattr(_module(name), ENVS[name].single)(**kwargs)


def situation_process(name: str, **kwargs) -> SituationProcess:
    """The situation process of an environment, for offline data without an agent."""
    return make_vec(name, num_envs=1, **kwargs).process


__all__ = ["ENVS", "BatchedCSMDP", "CSMDPSpec", "EnvAdapter", "EnvEntry", "FeedSource", "ReplaySource",
           "SingleCSMDPEnv", "SituationProcess", "SituationSource", "adapter", "check_kwargs", "get_spec", "make",
           "make_vec", "register", "register_env", "resolve_asked_env", "resolve_env", "resolve_meta",
           "resolve_recorded_env", "situation_process"]
