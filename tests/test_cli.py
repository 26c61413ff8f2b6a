"""The `cogol` command through `cogol_ros.cli.main` (in-process) and once as a process: train, eval and
situations on tracking with tiny budgets, and the exit code and message of each kind of bad input."""
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

from cogol_ros import cli, data
from cogol_ros.learn import trainer
from cogol_ros.deploy.bag import write_situations_bag
from cogol_ros.learn.evaluate import evaluate_policy
from cogol_ros.learn.policy import Policy

REPO = Path(__file__).resolve().parents[1]
TINY = ["--env", "tracking", "--steps", "400", "--num-envs", "2", "--learning-starts", "200", "--hidden", "16,16",
        "--batch-size", "16", "--quiet"]
"""One episode round (2 envs x 200 steps), SAC updates from step 200."""
TEST_Z = [[1.5], [3.0], [3.5]]
ROW = re.compile(r"^\s*(\S+)\s+(-?\d+\.\d\d)\s+\[\s*(-?\d+\.\d\d),\s*(-?\d+\.\d\d)\]\s+(\d+)$")
"""A row of `format_table`: z, mean return, [ci low, ci high], episodes."""


@dataclasses.dataclass
class TinyVAEConfig(trainer.TrainConfig):
    """TrainConfig with a VAE schedule small enough for a test: the CLI has no flags for it, and the
    default 500 pretraining updates alone take ~35 s on one core."""

    vae_pretrain_steps: int = 10
    """VAE updates before training."""
    vae_updates_per_episode: int = 2
    """VAE updates per episode round."""
    num_offline_per_z: int = 2
    """Generated offline sequences per test z when no file is given."""


def tiny_vae(mp: pytest.MonkeyPatch) -> None:
    """Make `cogol train` build TinyVAEConfig (cmd_train imports TrainConfig from the trainer at call time)."""
    mp.setattr(trainer, "TrainConfig", TinyVAEConfig)


def cogol(*argv: object) -> int:
    """Exit code of `cogol ARGV` run in this process; argparse errors exit via SystemExit."""
    try:
        return cli.main([str(a) for a in argv])
    except SystemExit as e:
        return e.code


def table_rows(stdout: str) -> list[tuple[str, float, float, float, int]]:
    rows = [m.groups() for line in stdout.splitlines() if (m := ROW.match(line))]
    return [(z, float(mean), float(lo), float(hi), int(n)) for z, mean, lo, hi, n in rows]


@pytest.fixture(scope="module")
def cogol_run(tmp_path_factory) -> Path:
    """OUT of one tiny `cogol train --algo cogol` with TensorBoard on."""
    out = tmp_path_factory.mktemp("cogol_run")
    with pytest.MonkeyPatch.context() as mp:
        tiny_vae(mp)
        assert cogol("train", *TINY, "--algo", "cogol", "--out", out) == 0
    return out


@pytest.fixture(scope="module")
def test_csv(tmp_path_factory) -> Path:
    """`cogol situations generate` of tracking's test z, 2 per z, as CSV."""
    path = tmp_path_factory.mktemp("situations") / "test.csv"
    assert cogol("situations", "generate", "--env", "tracking", "--z", "test", "--num-per-z", 2, "--out", path) == 0
    return path


# -- train ---------------------------------------------------------------------------------------

def test_train_cogol_writes_checkpoints_and_tensorboard(cogol_run):
    assert {p.name for p in cogol_run.iterdir()} == {"policy.safetensors", "resume.safetensors", "train.json", "tb"}
    policy = Policy.load(cogol_run / "policy.safetensors")
    assert (policy.meta["env"], policy.meta["algo"], policy.meta["steps"]) == ("tracking", "cogol", 400)
    assert policy.uses_belief and policy.meta["belief_dim"] > 0
    run = json.loads((cogol_run / "train.json").read_text())
    cfg = run["config"]
    assert (cfg["algo"], cfg["total_steps"], cfg["num_envs"], cfg["learning_starts"]) == ("cogol", 400, 2, 200)
    assert cfg["sac"]["hidden"] == [16, 16] and cfg["sac"]["batch_size"] == 16
    assert cfg["offline_situations"] is None
    assert cfg["vae_pretrain_steps"] == 10, "tiny_vae no longer reaches cmd_train (the run got slow)"
    assert [h["step"] for h in run["history"]] == [400]

    events = list((cogol_run / "tb").glob("events.out.tfevents.*"))
    assert len(events) == 1
    acc = EventAccumulator(str(cogol_run / "tb"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    assert {"charts/episodic_return", "charts/SPS"} <= set(tags)
    assert {"losses/qf1", "losses/actor"} <= set(tags), tags  # SAC updated from step 200
    (ret,) = acc.Scalars("charts/episodic_return")
    assert ret.step == 400 and ret.value == pytest.approx(run["history"][0]["return"], rel=1e-6)
    assert all(np.isfinite(acc.Scalars(t)[-1].value) for t in tags if t.startswith("losses/"))


def test_train_situational_without_tensorboard(tmp_path, capsys):
    out = tmp_path / "run"
    assert cogol("train", *TINY, "--algo", "situational", "--no-tensorboard", "--out", out) == 0
    assert capsys.readouterr().out.strip() == f"policy checkpoint: {out / 'policy.safetensors'}"
    assert {p.name for p in out.iterdir()} == {"policy.safetensors", "resume.safetensors", "train.json"}
    policy = Policy.load(out / "policy.safetensors")
    assert policy.meta["algo"] == "situational" and not policy.uses_belief
    assert json.loads((out / "train.json").read_text())["config"]["algo"] == "situational"


def test_train_takes_the_protocols_discount_kl_weight_and_decoder(tmp_path, capsys):
    """What a protocol fixes (`Protocol.gamma`, `kl_weight`, `decoder`) can be given to one `cogol train` run,
    so a protocol's run can be trained by hand; a VAE setting for an algorithm without a VAE is refused."""
    out = tmp_path / "run"
    assert cogol("train", *TINY, "--gamma", "0.7", "--kl-weight", "0.5", "--decoder", "mixture",
                 "--reconstruction-steps", "4", "--no-tensorboard", "--out", out) == 0
    cfg = json.loads((out / "train.json").read_text())["config"]
    assert cfg["sac"]["gamma"] == 0.7 and cfg["vae"]["kl_weight"] == 0.5 and cfg["vae"]["decoder"] == "mixture"
    assert cfg["vae"]["reconstruction_steps"] == 4
    assert cfg["vae"]["situation_dim"] == 2  # tracking's (target_cos, target_sin)
    capsys.readouterr()
    assert cogol("train", *TINY, "--algo", "situational", "--kl-weight", "0.5", "--out", tmp_path / "s") == 2
    assert "situational does not have" in capsys.readouterr().err


def test_train_bad_choices_exit_2(tmp_path, capsys):
    assert cogol("train", *TINY, "--algo", "nonsense", "--out", tmp_path / "a") == 2
    assert "invalid choice: 'nonsense'" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("command", [["train", *TINY[2:], "--out", "OUT"],
                                     ["situations", "generate", "--out", "OUT.npz"]])
def test_unknown_env_exits_2_naming_the_known_ones(command, tmp_path, capsys):
    argv = [str(tmp_path / a) if a.startswith("OUT") else a for a in command]
    assert cogol(*argv, "--env", "nonsense") == 2
    err = capsys.readouterr().err
    assert "nonsense" in err and "tracking" in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_bad_env_arg_exits_2(tmp_path, capsys):
    code = cogol("train", *TINY, "--algo", "situational", "--env-arg", "foo", "--out", tmp_path / "a")
    assert code == 2 and capsys.readouterr().err.startswith("cogol: error: --env-arg 'foo'")


def test_train_zero_steps_exits_2(tmp_path, capsys):
    code = cogol("train", *TINY, "--algo", "situational", "--no-tensorboard", "--steps", 0, "--out", tmp_path)
    assert code == 2 and "steps" in capsys.readouterr().err


# -- eval ----------------------------------------------------------------------------------------

def test_eval_test_set_table_and_json(cogol_run, tmp_path, capsys):
    ckpt, out = cogol_run / "policy.safetensors", tmp_path / "res" / "eval.json"
    assert cogol("eval", ckpt, "--z", "test", "--episodes", 2, "--json", out) == 0
    stdout = capsys.readouterr().out
    result = json.loads(out.read_text())
    assert (result["env"], result["algo"], result["episodes"], result["seed"]) == ("tracking", "cogol", 2, 0)
    assert [r["z"] for r in result["per_z"]] == TEST_Z
    for r in result["per_z"] + [result["pooled"]]:
        lo, hi = r["ci95"]
        assert np.all(np.isfinite(r["returns"])) and lo <= r["mean"] <= hi
        assert r["mean"] == pytest.approx(np.mean(r["returns"]))
    assert [len(r["returns"]) for r in result["per_z"]] == [2, 2, 2]
    assert result["pooled"]["returns"] == [v for r in result["per_z"] for v in r["returns"]]
    # the CLI passes z, episodes and seed through: the same numbers as the library call
    direct = evaluate_policy(Policy.load(ckpt), "tracking", np.asarray(TEST_Z), episodes=2, seed=0)
    assert result["per_z"][0]["returns"] == direct["per_z"][0]["returns"]
    assert result["pooled"]["returns"] == direct["pooled"]["returns"]

    rows = table_rows(stdout)
    assert [z for z, *_ in rows] == ["1.5", "3", "3.5", "pooled"]
    assert [n for *_, n in rows] == [2, 2, 2, 6]
    for (_, mean, lo, hi, _), r in zip(rows, result["per_z"] + [result["pooled"]]):
        assert (mean, lo, hi) == tuple(round(v, 2) for v in (r["mean"], *r["ci95"]))
    assert stdout.strip().endswith(f"wrote {out}")


def test_eval_z_rows(cogol_run, capsys):
    assert cogol("eval", cogol_run / "policy.safetensors", "--z", "1.5;3.0", "--episodes", 1) == 0
    rows = table_rows(capsys.readouterr().out)
    assert [(z, n) for z, *_, n in rows] == [("1.5", 1), ("3", 1), ("pooled", 2)]


@pytest.mark.parametrize("z, says", [("fast", "not a z-set name (train, test"), ("1.5,2", "needs 1 finite values"),
                                     ("1.5;x", "nor numbers")])
def test_eval_bad_z_exits_2(cogol_run, capsys, z, says):
    assert cogol("eval", cogol_run / "policy.safetensors", "--z", z, "--episodes", 1) == 2
    cap = capsys.readouterr()
    assert cap.err.startswith(f"cogol: error: --z {z!r}: ") and says in cap.err
    assert cap.out == ""


def test_eval_missing_checkpoint_exits_2(tmp_path, capsys):
    assert cogol("eval", tmp_path / "none.safetensors") == 2
    assert "none.safetensors" in capsys.readouterr().err


def test_eval_of_an_inventory_checkpoint_prints_its_kpis(tmp_path, capsys):
    """`cogol eval` of a learned inventory policy (days-of-cover action) gives the same warehouse KPI table as of a
    rule file, and its JSON keeps each episode's profit."""
    from cogol_ros.learn.sac import SACConfig
    from cogol_ros.learn.trainer import TrainConfig, Trainer

    cfg = TrainConfig(env="inventory", algo="situational", total_steps=200, num_envs=2, learning_starts=100,
                      env_kwargs={"action": "days_of_cover"}, sac=SACConfig(hidden=(16, 16), batch_size=16))
    ckpt = Trainer(cfg, tmp_path / "run").run(progress=False, tensorboard=False)
    out = tmp_path / "eval.json"
    assert cogol("eval", ckpt, "--z", "5,0,7,0.1,0.05;30,0.8,364,0.8,0.4", "--episodes", 2, "--json", out) == 0
    table = capsys.readouterr().out
    assert "fill" in table and "5,0,7,0.1,0.05" in table and "30,0.8,364,0.8,0.4" in table
    res = json.loads(out.read_text())
    assert res["algo"] == "situational" and [len(r["episode_profit"]) for r in res["per_z"]] == [2, 2]


# -- situations ----------------------------------------------------------------------------------

def test_situations_generate_csv_and_npz(test_csv, tmp_path, capsys):
    npz = tmp_path / "test.npz"
    assert cogol("situations", "generate", "--env", "tracking", "--z", "test", "--num-per-z", 2, "--out", npz) == 0
    assert capsys.readouterr().out.strip() == f"wrote 6 sequences x 200 steps to {npz}"
    expected = data.generate("tracking", "test", 2, seed=0)
    assert data.load(npz) == expected
    assert data.load(test_csv, env="tracking") == expected  # the CSV round trip is exact
    np.testing.assert_array_equal(expected.z, np.repeat(TEST_Z, 2, axis=0))


def test_train_uses_offline_situations(test_csv, tmp_path, monkeypatch):
    tiny_vae(monkeypatch)
    loaded = []
    real_load = data.load

    def spy(path, *args, **kwargs):
        loaded.append((Path(path), real_load(path, *args, **kwargs)))
        return loaded[-1][1]

    monkeypatch.setattr(data, "load", spy)
    out = tmp_path / "run"
    assert cogol("train", *TINY, "--algo", "cogol", "--no-tensorboard", "--offline-situations", test_csv,
                 "--out", out) == 0
    assert [p for p, _ in loaded] == [test_csv]
    assert loaded[0][1] == data.generate("tracking", "test", 2, seed=0)
    assert json.loads((out / "train.json").read_text())["config"]["offline_situations"] == str(test_csv)
    assert (out / "policy.safetensors").exists()


def test_train_corrupted_csv_exits_2_naming_file_and_line(test_csv, tmp_path, capsys):
    lines = test_csv.read_text().splitlines()
    cells = lines[4].split(",")  # line 5 of the file: episode 0, step 3
    cells[2] = "nan"
    lines[4] = ",".join(cells)
    bad = tmp_path / "bad.csv"
    bad.write_text("\n".join(lines) + "\n")
    out = tmp_path / "run"
    assert cogol("train", *TINY, "--algo", "cogol", "--no-tensorboard", "--offline-situations", bad, "--out", out) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"cogol: error: {bad}: line 5: ") and "target_cos" in err and "finite" in err
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_situations_from_bag_is_exact(tmp_path, capsys, suffix):
    original = data.generate("tracking", "test", 1, length=50, seed=7)
    bag = tmp_path / "bag"
    write_situations_bag(bag, original)
    out = tmp_path / f"from_bag{suffix}"
    assert cogol("situations", "from-bag", bag, "--env", "tracking", "--complete-only", "--out", out) == 0
    assert capsys.readouterr().out.strip() == f"wrote 3 sequences x 50 steps of target_cos, target_sin to {out}"
    assert data.load(out, env="tracking") == original  # values, channels, z from the episode events, env


def test_situations_from_bag_missing_bag_exits_2(tmp_path, capsys):
    assert cogol("situations", "from-bag", tmp_path / "nobag", "--out", tmp_path / "x.npz") == 2
    assert "nobag" in capsys.readouterr().err and not (tmp_path / "x.npz").exists()


# -- as a process --------------------------------------------------------------------------------

def test_cogol_as_a_process(tmp_path):
    """`python -m cogol_ros.cli`: exit code 0 with the file written, then 2 with one line on stderr."""
    env = dict(os.environ, PYTHONPATH=str(REPO))

    def run(*argv):
        return subprocess.run([sys.executable, "-m", "cogol_ros.cli", *map(str, argv)], cwd=REPO, env=env,
                              capture_output=True, text=True, timeout=120)

    out = tmp_path / "s.npz"
    ok = run("situations", "generate", "--z", "1.5", "--num-per-z", 1, "--length", 20, "--out", out)
    assert ok.returncode == 0, ok.stderr
    assert ok.stdout.strip() == f"wrote 1 sequences x 20 steps to {out}"
    assert data.load(out) == data.generate("tracking", [[1.5]], 1, length=20, seed=0)
    bad = run("situations", "generate", "--z", "1.5;x", "--out", tmp_path / "t.npz")
    assert bad.returncode == 2 and bad.stdout == ""
    assert bad.stderr.startswith("cogol: error: --z '1.5;x': ") and "Traceback" not in bad.stderr


def test_the_demos_notes_name_the_shipped_seeds_and_quote_the_headline_claims_as_their_json_has_them():
    """What the demo prints beside its own episodes comes from the shipped selection records: each checkpoint's seed
    and rank and the protocol it comes from (the headline one, retrained: its scores beside the protocol's row), and
    the headline protocol's listed claims, which equal those of the headline result (so its one sample cannot be
    read as the conclusion, nor an exploratory result as the headline)."""
    from cogol_bringup import demo

    sel = json.loads((demo.ASSETS / "tracking_selection.json").read_text())
    text = demo.tracking_selection_note(sel, 3.0)
    for algo, s in sel["algos"].items():
        assert f"{algo:>12}: seed {s['seed']}, rank {s['rank']}" in text
        if "reproduced" in s and not s["reproduced"]:  # a retrained seed says how far it is from its row
            assert f"pooled test return {s['pooled_test_return_retrained']:.1f}, at most" in text
    assert sel["protocol"] == sel["headline"]["protocol"] and f"the headline protocol {sel['protocol']!r} (" in text
    inventory = json.loads((demo.ASSETS / "inventory_selection.json").read_text())
    for sel, text, path in ((sel, text, "lab/results/tracking/confirmatory/tracking.json"),
                            (inventory, demo.inventory_selection_note(inventory),
                             "lab/results/inventory/6-confirmatory/inventory.json")):
        result = json.loads((REPO / path).read_text())["summary"]["confirmatory"]
        assert sel["headline"]["result"] == path and sel["headline"]["protocol"] == result["protocol"]
        assert len(sel["headline"]["claims"]) == len(result["claims"])
        for shipped, c in zip(sel["headline"]["claims"], result["claims"]):
            assert shipped == {k: c[k] for k in shipped}
            line = (f"{'holds' if c['holds'] else 'not established'}: {c['name']}: {c['mean']:+.1f} "
                    f"[{c['ci95'][0]:+.1f}, {c['ci95'][1]:+.1f}], Holm p {c['p_holm']:.2g}")
            assert line in text, line
        assert "paired" not in sel or "cogol - situational per seed" not in text  # no exploratory comparison


def test_an_import_that_ctrl_c_interrupts_exits_130_quietly(monkeypatch, capsys):
    """Ctrl-C during an extension's initialisation reaches main as an ImportError raised from the
    KeyboardInterrupt (pybind11's module init): the same one line and 130 as a bare Ctrl-C; any other
    ImportError is not taken for an interrupt."""
    import argparse

    def parser_raising(exc):
        p = argparse.ArgumentParser()

        def run(_):
            raise exc
        p.set_defaults(func=run)
        return lambda: p

    def from_ctrl_c():
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as e:
            raise ImportError("initialization failed") from e

    try:
        from_ctrl_c()
    except ImportError as e:
        wrapped = e
    monkeypatch.setattr(cli, "build_parser", parser_raising(wrapped))
    assert cli.main([]) == 130
    assert capsys.readouterr().err.strip() == "cogol: interrupted"
    monkeypatch.setattr(cli, "build_parser", parser_raising(ImportError("no such module")))
    with pytest.raises(ImportError, match="no such module"):
        cli.main([])
