"""The fair tuning rule (lab/reproduce/tuning.py): the same candidates, budget and coordinate search for every
algorithm, each on a held-out z of its own training set, and the protocol's per-algorithm settings it feeds."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

import pytest

from lab.reproduce import tuning as tuning_module
from lab.reproduce.runs import train_config
from lab.reproduce.tracking import TrackingExperiment
from lab.reproduce.tuning import TuningRule, rule_of, tune

BEST = {"cogol": (0.9, -3.0, 1.0), "oracle": (0.99, None, 0.5)}
"""The setting each fake algorithm scores best at: (gamma, target entropy, updates per step)."""


def fake_group(job):
    """A stand-in for train_and_eval_group: a score from the job's setting, distance to its algorithm's BEST."""
    algo, seeds, exp, out = job
    over = exp["train_overrides"]
    g, te, ups = over["sac"]["gamma"], over["sac"].get("target_entropy"), over["updates_per_step"]
    bg, bte, bups = BEST[algo]
    score = -abs(g - bg) - (0.0 if te == bte else 0.5) - abs(ups - bups)
    fake_group.jobs.append(job)
    return [{"algo": algo, "seed": s, "per_z": {z: score for z in exp["eval_sets"]}} for s in seeds]


def test_every_algorithm_gets_the_same_search_and_its_own_best(tmp_path, monkeypatch):
    fake_group.jobs = []
    monkeypatch.setattr(tuning_module, "train_and_eval_group", fake_group)
    rule = TuningRule(gammas=(0.99, 0.9, 0.7), target_entropies=(None, -3.0), updates_per_step=(0.5, 1.0),
                      seeds=(100, 101), steps=1234)
    exp = TrackingExperiment(algos=("cogol", "oracle"), workers=1)
    out = tune(exp, tmp_path, rule)
    assert out["chosen"]["cogol"] == {"gamma": 0.9, "target_entropy": -3.0, "updates_per_step": 1.0}
    assert out["chosen"]["oracle"] == {"gamma": 0.99, "target_entropy": None, "updates_per_step": 0.5}
    assert out["overrides"]["cogol"] == {"sac": {"gamma": 0.9, "target_entropy": -3.0}, "updates_per_step": 1.0}
    # the same number of candidate runs for each algorithm, stage by stage (3 + 2 + 2)
    assert [len(s) for s in out["stages"]["cogol"]] == [len(s) for s in out["stages"]["oracle"]] == [3, 2, 2]
    jobs = {a: [j for j in fake_group.jobs if j[0] == a] for a in ("cogol", "oracle")}
    assert len(jobs["cogol"]) == len(jobs["oracle"]) == 7
    for algo, (fit, held) in (("cogol", ("train_inner", "val_extrap")), ("oracle", ("test_inner", "test_val"))):
        for _, seeds, e, _ in jobs[algo]:
            assert seeds == (100, 101) and e["steps"] == 1234 and e["eval_sets"] == (held,)
            assert e["train_overrides"]["z_set"] == fit
            # COGOL's offline data while tuning: the held-out z; the oracle has none
            assert e["train_overrides"].get("offline_z_set") == (held if algo == "cogol" else None)
    assert json.loads((tmp_path / "tuning.json").read_text())["chosen"] == json.loads(json.dumps(out["chosen"]))


def test_a_tie_keeps_the_first_candidate(tmp_path, monkeypatch):
    calls = []

    def flat(job):
        calls.append(job)
        return [{"algo": job[0], "seed": s, "per_z": {"2.5": -1.0}} for s in job[1]]

    monkeypatch.setattr(tuning_module, "train_and_eval_group", flat)
    out = tune(TrackingExperiment(algos=("situational",), workers=1), tmp_path,
               TuningRule(gammas=(0.9, 0.7), target_entropies=(None,), updates_per_step=(0.5,)))
    assert out["chosen"]["situational"] == {"gamma": 0.9, "target_entropy": None, "updates_per_step": 0.5}


def test_per_algo_settings_reach_the_train_config_and_the_rule_survives_asdict():
    from dataclasses import asdict

    exp = TrackingExperiment(gamma=0.7, per_algo={"cogol": {"sac": {"gamma": 0.9, "target_entropy": -3.0},
                                                            "updates_per_step": 1.0}},
                             tuning=TuningRule(gammas=(0.9,)))
    d = asdict(exp)
    cogol, situational = train_config("cogol", 0, d), train_config("situational", 0, d)
    assert (cogol.sac.gamma, cogol.sac.target_entropy, cogol.updates_per_step) == (0.9, -3.0, 1.0)
    assert (situational.sac.gamma, situational.updates_per_step) == (0.7, 0.5)
    assert rule_of(json.loads(json.dumps(d))["tuning"]) == TuningRule(gammas=(0.9,))
    with pytest.raises(ValueError, match="at least one"):
        TuningRule(gammas=())


def test_a_kl_choice_reads_the_rules_pick_and_reaches_every_vae(tmp_path):
    from dataclasses import asdict

    from lab.reproduce.inventory import InventoryExperiment
    from lab.reproduce.tuning import chosen_kl, tuned_protocol

    sweep = tmp_path / "relabel_check.json"
    sweep.write_text(json.dumps({"complete": True, "choice": {"by_offline_fit": "vae.kl_weight=0.1",
                                                              "by_train_separation": "vae.kl_weight=0.03"}}))
    assert chosen_kl(f"{sweep}#by_train_separation") == 0.03
    exp, tuned = tuned_protocol(TrackingExperiment(kl_choice=f"{sweep}#by_offline_fit"), tmp_path)
    assert tuned is None and exp.kl_weight == 0.1 and train_config("cogol", 0, asdict(exp)).vae.kl_weight == 0.1
    inv, _ = tuned_protocol(InventoryExperiment(kl_choice=f"{sweep}#by_offline_fit"), tmp_path)
    assert train_config("cogol-no-offdyn", 0, asdict(inv)).vae.kl_weight == 0.1  # its VAE is in train_overrides
    for bad, match in ((f"{sweep}#nope", "no choice"), (f"{tmp_path}/none.json#by_offline_fit", "not there"),
                       (str(sweep), "rule")):
        with pytest.raises(ValueError, match=match):
            chosen_kl(bad)
    sweep.write_text(json.dumps({"choice": {"by_offline_fit": "vae.kl_weight=0.1"}}))
    with pytest.raises(ValueError, match="not complete"):
        chosen_kl(f"{sweep}#by_offline_fit")


@pytest.mark.timeout(600)
def test_a_confirmatory_tracking_run_tunes_first_and_writes_its_claims(tmp_path):
    """The confirmatory path end to end at a tiny budget: tuning stage (each algorithm on its own split), the
    protocol's runs under the choices, `summary.confirmatory` in the issue's format with Holm over the claims."""
    from lab.reproduce.tracking import run_tracking

    tiny = {"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5, "vae_updates_per_episode": 1,
            "num_offline_per_z": 2, "sac": {"batch_size": 16}}
    claims = ({"name": "relabelling at 3.5", "a": "cogol", "b": "oracle", "where": "3.5"},
              {"name": "within 10%", "a": "cogol", "b": "oracle", "where": "test pooled", "scale": 1.1})
    exp = TrackingExperiment(seeds=(0, 1), algos=("cogol", "oracle"), steps=400, eval_episodes=2, workers=1,
                             hidden=(16, 16), train_overrides=tiny, gamma=None, claims=claims,
                             tuning=TuningRule(gammas=(0.9, 0.7), target_entropies=(None,), updates_per_step=(0.5,),
                                               seeds=(100,), steps=400))
    saved = run_tracking(tmp_path, exp)
    chosen = saved["tuning"]["chosen"]
    assert set(chosen) == {"cogol", "oracle"} and (tmp_path / "tuning" / "tuning.json").exists()
    for r in saved["runs"]:  # each protocol run trained with its algorithm's tuned discount
        cfg = json.loads((tmp_path / "runs" / "tracking" / f"{r['algo']}_s{r['seed']}" / "train.json").read_text())
        assert cfg["config"]["sac"]["gamma"] == chosen[r["algo"]]["gamma"]
    assert (tmp_path / "tuning" / "oracle").is_dir() and saved["protocol"]["per_algo"] == {}
    block = saved["summary"]["confirmatory"]
    assert block["protocol"] == exp.version and [c["name"] for c in block["claims"]] == [c["name"] for c in claims]
    for c in block["claims"]:
        assert set(c) >= {"name", "comparison", "where", "mean", "ci95", "p", "p_holm", "holds"}
        assert c["p_holm"] >= c["p"] and isinstance(c["holds"], bool)
    assert block["claims"][1]["comparison"] == "cogol-1.1x-oracle" and block["claims"][1]["where"] == "test pooled"
    rc = next(r for r in saved["runs"] if r["algo"] == "cogol")["relabel_check"]
    assert set(rc) == {"1.5", "3", "3.5"} and all(np.isfinite(v["imagined_speed_mean"]) for v in rc.values())
    # a fresh clone has the committed scores, not the ignored checkpoints: the tuning re-trains nothing
    import shutil
    from lab.reproduce.runs import result_path
    from lab.reproduce.tuning import tune

    cands = sorted((tmp_path / "tuning").glob("*/*/runs"))
    assert cands and all(result_path(d).exists() for c in cands for d in c.iterdir())
    for c in cands:
        shutil.rmtree(c)
    again = tune(exp, tmp_path / "tuning", exp.tuning)
    assert again["chosen"] == chosen and not any(c.exists() for c in cands)
    # a protocol's own runs keep theirs beside its result
    stored = result_path(tmp_path / "runs" / "tracking" / "cogol_s0")
    assert stored == tmp_path / "run_results" / "tracking" / "cogol_s0.json" and stored.exists()
    # committed files name no folder of the machine that trained them; the runs in memory point at the checkpoints
    written = [p for p in tmp_path.glob("**/*.json") if "run_results" in p.parts or p.name == "tracking.json"]
    assert written and not any(str(tmp_path) in p.read_text() for p in written)
    assert json.loads(stored.read_text())["result"]["policy"] == "policy.safetensors"
    assert all(Path(r["policy"]).exists() for r in saved["runs"])


def _sleep_and_tell(path: str) -> None:
    import os
    import time

    with open(path, "w") as f:
        f.write(str(os.getpid()))
    time.sleep(120)


def test_a_killed_reproduce_leaves_no_pool_worker_training_on(tmp_path):
    """The experiments' pool workers die with the process that spawned them (a killed command's orphans
    trained on into the run folders of the command restarted after it)."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    tell = tmp_path / "worker.pid"
    script = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
              "from lab.reproduce.runs import process_pool\n"
              "from test_tuning import _sleep_and_tell\n"
              "if __name__ == '__main__':\n"
              "    with process_pool(1) as pool:\n"
              f"        pool.submit(_sleep_and_tell, {str(tell)!r}).result()\n")
    (tmp_path / "parent.py").write_text(script)
    root = str(Path(__file__).parents[1])  # this checkout's package, not an installed copy
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, str(tmp_path / "parent.py")], cwd=root, env=env)
    try:
        deadline = time.monotonic() + 60
        while not (tell.exists() and tell.read_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        worker = int(tell.read_text())
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10
        while Path(f"/proc/{worker}").exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not Path(f"/proc/{worker}").exists() or "Z" in Path(f"/proc/{worker}/stat").read_text().split()[2]
    finally:
        parent.kill()


def test_every_committed_run_result_still_matches_a_config_of_the_current_code():
    """A fresh clone re-trains only the runs without a committed result (`runs.stored_result`): a field added to
    TrainConfig or VAEConfig since a result was written must not make it stale while the field holds its default."""
    from pathlib import Path

    from cogol_ros.learn.trainer import TrainConfig
    from lab.reproduce.runs import _same_config

    figures = Path(__file__).resolve().parents[1] / "lab" / "results"
    files = sorted(figures.glob("**/run_results/**/*.json"))
    assert files
    for path in files:
        saved = json.loads(path.read_text())["config"]
        assert _same_config(TrainConfig.from_dict(saved), saved), path
    # and a changed VAE field is still a different config
    saved = next(c for c in (json.loads(p.read_text())["config"] for p in files) if isinstance(c.get("vae"), dict))
    cfg = TrainConfig.from_dict({**saved, "vae": {**saved["vae"], "reconstruction_steps": 4}})
    assert not _same_config(cfg, saved)


def test_a_run_trained_in_another_clone_matches_by_its_offline_file_name_not_its_folder():
    """A committed COGOL result names the offline situations of the machine that trained it; a clone at another
    path must reuse it (the protocol writes that file into its own folder), and a different file must not."""
    from cogol_ros.learn.trainer import TrainConfig
    from lab.reproduce.runs import _same_config

    cfg = TrainConfig(env="tracking", algo="cogol", offline_situations="/here/clone/p/offline_test_situations.npz")
    saved = json.loads(json.dumps(cfg.to_dict(), default=str))
    assert _same_config(cfg, {**saved, "offline_situations": "/elsewhere/main/p/offline_test_situations.npz"})
    assert not _same_config(cfg, {**saved, "offline_situations": "/here/clone/p/other_situations.npz"})
    assert not _same_config(cfg, {**saved, "offline_situations": None})


def test_a_written_result_names_its_input_files_relative_to_its_own_folder(tmp_path):
    """store_result and write_result: the offline situations, the history and the checkpoint are written relative
    to the result's folder (a committed file names no folder of the machine that wrote it), the same run config
    still matches, and a field that is not a file path keeps its text."""
    from cogol_ros.learn.trainer import TrainConfig
    from lab.reproduce.results import write_result
    from lab.reproduce.runs import _same_config, result_path, store_result

    offline = tmp_path / "p" / "offline_test_situations.npz"
    cfg = TrainConfig(env="tracking", algo="cogol", offline_situations=str(offline))
    run_dir = tmp_path / "p" / "runs" / "tracking" / "cogol_s0"
    store_result(cfg, run_dir, {"eval_seeds": 1}, {"returns": [1.0]})
    doc = json.loads(result_path(run_dir).read_text())
    assert str(tmp_path) not in json.dumps(doc)
    assert (result_path(run_dir).parent / doc["config"]["offline_situations"]).resolve() == offline
    assert _same_config(cfg, doc["config"])
    path = write_result(tmp_path / "p", {"experiment": "x", "cogol_offline": str(offline), "note": str(offline),
                                        "runs": [{"checkpoint": str(tmp_path / "c.safetensors")}]})
    doc = json.loads(path.read_text())
    assert doc["cogol_offline"] == "offline_test_situations.npz" and doc["runs"][0]["checkpoint"] == "../c.safetensors"
    assert doc["note"] == str(offline)


def test_candidate_scores_read_the_committed_results_as_tune_scores_them(tmp_path, capsys):
    from lab.reproduce.tuning import candidate_scores, main

    for seed, per_z in ((100, {"a": -10.0, "b": -20.0}), (101, {"a": -30.0, "b": -40.0})):
        f = tmp_path / "cogol" / "gamma=0.9_entropy=default_ups=0.5" / "run_results" / f"cogol_s{seed}.json"
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(json.dumps({"result": {"per_z": per_z}}))
    (tmp_path / "situational" / "gamma=0.99_entropy=default_ups=0.5" / "runs").mkdir(parents=True)  # unfinished
    assert candidate_scores(tmp_path) == {"cogol": {"gamma=0.9_entropy=default_ups=0.5": -25.0}}
    assert main([str(tmp_path)]) == 0 and "-25.0" in capsys.readouterr().out
