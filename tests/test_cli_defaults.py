"""One source per default: every `cogol` option that sets a config field defaults to that field's default, and the
stack's node fields default to the node configs' (a literal restated in the parser or in StackConfig that drifts
from its dataclass fails here)."""
from __future__ import annotations

import argparse
import dataclasses
import inspect

import pytest

from cogol_ros.cli import build_parser


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """{"train": ..., "situations from-history": ...}: every (nested) subcommand's parser."""
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                nested = _subparsers(sub)
                out.update({f"{name} {k}": v for k, v in nested.items()} if nested else {name: sub})
    return out


def _defaults(parser: argparse.ArgumentParser) -> dict[str, object]:
    return {a.dest: a.default for a in parser._actions if a.dest not in ("help",) and a.option_strings}


def _field_defaults(cls) -> dict[str, object]:
    out = {}
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _sources():
    from cogol_ros.data.history import HistoryConfig
    from cogol_bringup.demo import DemoConfig
    from cogol_bringup.stack import StackConfig
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig

    # subcommand -> [(dataclass, {option dest: field name where they differ, None: not the field's type})]
    # train's --env defaults to None: TrainConfig.env for the SAC family (the command fills it in), or a hindsight
    # learner's own env
    return {"train": [(TrainConfig, {"steps": "total_steps", "checkpoint_every": "checkpoint_every_episodes",
                                     "env": None}),
                      (SACConfig, {})],
            "up": [(StackConfig, {"z": None})],  # --z is text ("3.0,1.5"), parsed by the command
            "situations from-history": [(HistoryConfig, {"sku": "skus"})],
            "demo": [(DemoConfig, {})]}


@pytest.mark.parametrize("command", sorted(_sources()))
def test_each_cli_default_is_its_dataclass_default(command):
    parser = _subparsers(build_parser())[command]
    given = _defaults(parser)
    checked = []
    for cls, renamed in _sources()[command]:
        fields = _field_defaults(cls)
        for dest, default in given.items():
            name = renamed.get(dest, dest)
            if name is None or name not in fields:
                continue
            want = fields[name]
            if isinstance(want, tuple) and isinstance(default, str):  # "256,256" for (256, 256)
                want = ",".join(map(str, want))
            assert default == want, f"cogol {command} --{dest.replace('_', '-')}: {default!r} != {cls.__name__}.{name} {want!r}"
            checked.append(dest)
    assert len(checked) >= 3, (command, checked)  # the mapping still reaches the options


def test_eval_and_report_defaults_are_their_functions():
    from cogol_ros.deploy.report import PLOT_EPISODES, write_report
    from cogol_ros.learn.evaluate import evaluate_policy

    subs = _subparsers(build_parser())
    signature = inspect.signature(evaluate_policy).parameters
    evaluated = _defaults(subs["eval"])
    assert evaluated["episodes"] == signature["episodes"].default and evaluated["seed"] == signature["seed"].default
    assert _defaults(subs["report"])["plot_episodes"] == PLOT_EPISODES == \
        inspect.signature(write_report).parameters["plot_episodes"].default


def test_the_stacks_node_fields_default_to_the_node_configs():
    """StackConfig's sim and policy fields are the node configs' defaults; the long waits of the demo and of
    `cogol reproduce deploy` are one constant."""
    from cogol_bringup.stack import PATIENT_TIMEOUTS, StackConfig
    from lab.reproduce.deploy import DeployExperiment
    from policy_node import PolicyNodeConfig
    from sim_node.loop import SimConfig

    stack, sim, policy = (_field_defaults(c) for c in (StackConfig, SimConfig, PolicyNodeConfig))
    shared = {"env", "z_set", "seed", "mode", "rate", "action_timeout"}
    assert shared <= set(stack) and {k: stack[k] for k in shared} == {k: sim[k] for k in shared}
    assert stack["input_timeout"] == policy["input_timeout"]
    assert stack["episodes"] == 1 and sim["episodes"] == 0  # a stack ends; a sim alone may run for ever
    deploy = DeployExperiment()
    assert {"action_timeout": deploy.action_timeout, "input_timeout": deploy.input_timeout} == PATIENT_TIMEOUTS
    assert PATIENT_TIMEOUTS["action_timeout"] > sim["action_timeout"]
    assert PATIENT_TIMEOUTS["input_timeout"] > policy["input_timeout"]
