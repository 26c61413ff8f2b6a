"""Named protocols (`versioned`, `cogol reproduce NAME --protocol`) and the protocol's VAE fields: an
earlier protocol stays runnable by name, so each figure's command reproduces it, and the decoder and KL
weight a protocol fixes reach every run that has a VAE (and only those); each protocol's results go into a
folder of their own (`reproduce.results`, `reproduce.experiments`)."""
from dataclasses import asdict

import pytest

from lab.reproduce import CheetahExperiment, InventoryExperiment
from lab.reproduce.runs import train_config, versioned


def test_the_default_protocol_is_the_headline_and_the_others_are_named():
    latest = versioned(CheetahExperiment)
    assert latest == versioned(CheetahExperiment, "confirmatory") and latest.version == CheetahExperiment.HEADLINE
    assert CheetahExperiment() == versioned(CheetahExperiment, CheetahExperiment.BASE)
    old = versioned(CheetahExperiment, "60k", seeds=(0,))
    assert (old.steps, old.kl_weight, old.decoder, old.version, old.seeds) == (60_000, 0.3, None, "60k", (0,))
    with pytest.raises(ValueError, match="unknown protocol 'nope'; known: 60k, 300k-mixture"):
        versioned(CheetahExperiment, "nope")


def test_a_class_without_named_protocols_refuses_a_name():
    from dataclasses import dataclass

    @dataclass
    class Unnamed:
        steps: int = 1

    assert versioned(Unnamed, steps=10).steps == 10
    with pytest.raises(ValueError, match="one protocol only"):
        versioned(Unnamed, "v1")


def test_every_experiment_names_its_protocols_its_default_and_the_one_the_summary_quotes(capsys):
    import re

    from lab.reproduce import EXPERIMENTS

    assert set(EXPERIMENTS) == {"tracking", "belief", "cheetah", "inventory", "deploy", "theory", "lost-sales",
                                "lost-sales-learned", "lost-sales-offline"}
    for name, entry in EXPERIMENTS.items():
        cls = entry.protocol
        for mark in ("VERSIONS", "BASE", "HEADLINE"):
            assert hasattr(cls, mark), f"{cls.__name__} has no {mark}"
        assert not hasattr(cls, "LATEST"), name  # one default: the headline
        assert cls.BASE in cls.VERSIONS and cls.HEADLINE in cls.VERSIONS, name
        assert cls.VERSIONS[cls.BASE] == {} and cls().version == cls.BASE  # the class's defaults are its BASE
        assert versioned(cls) == versioned(cls, cls.HEADLINE)  # `cogol reproduce NAME` runs the headline
        for version in cls.VERSIONS:
            assert versioned(cls, version).version == version
    # `cogol reproduce NAME` offers exactly these
    from cogol_ros.cli import build_parser

    with pytest.raises(SystemExit):
        build_parser().parse_args(["reproduce", "nope"])
    offered = re.search(r"choose from (.*)\)", capsys.readouterr().err).group(1)
    assert set(re.findall(r"'([a-z-]+)'", offered)) == set(EXPERIMENTS)


def test_the_inventory_protocols_fix_what_each_changed():
    from lab.reproduce.inventory import FIRST_LEARNING

    v = {name: versioned(InventoryExperiment, name) for name in InventoryExperiment.VERSIONS}
    assert v["5-residual-gamma-0.9"] == InventoryExperiment()
    assert (v["5-residual-gamma-0.9"].learning.action, v["5-residual-gamma-0.9"].learning.gamma) == ("cover_factor", 0.9)
    for name, action in (("2-units", "order_up_to"), ("3-days-of-cover", "days_of_cover"), ("4-residual", "cover_factor")):
        for exp in (v[name], v[f"{name}-k3"]):
            assert exp.env_kwargs["action"] == action and exp.train_overrides["sac"]["gamma"] == 0.99
        assert "num_skus" not in v[name].env_kwargs and v[f"{name}-k3"].env_kwargs["num_skus"] == 3
    for name in ("1-order-quantity", "1-order-quantity-100k"):
        exp = v[name]
        assert exp.env_kwargs == {"action": "order_quantity"} and exp.seeds == (0, 1, 2) and not exp.batch_seeds
        assert exp.train_overrides["normalizer_warmup"] is True and exp.train_overrides["sac"]["reward_scale"] == 1.0
        assert exp.train_overrides["vae"]["kl_weight"] == FIRST_LEARNING["kl_weight"] == 0.3
    assert (v["1-order-quantity"].steps, v["1-order-quantity-100k"].steps) == (40_000, 100_000)


def test_the_inventory_confirmatory_vae_decodes_the_level_from_the_calendar_and_the_others_keep_theirs():
    """6-confirmatory's decoder reads the calendar channels of c_t-1 (found by name, so a 3-SKU situation gets its
    own indices) and models the day's demand; protocols 1-5 keep the VAE config their runs were trained with."""
    from cogol_ros.envs import get_spec
    from lab.reproduce.inventory import InventoryLearning
    from lab.reproduce.runs import train_config

    conf = train_config("cogol", 0, asdict(versioned(InventoryExperiment, "6-confirmatory")))
    names = get_spec("inventory").situation_names
    assert [names[i] for i in conf.vae.decoder_channels] == ["calendar_cos", "calendar_sin"]
    assert conf.vae.decoder_target == "level_unread" and conf.vae_updates_per_episode == 120
    k3 = InventoryLearning(decoder_reads="calendar").vae_fields(get_spec("inventory", num_skus=3).situation_names)
    assert k3["decoder_channels"] == (3, 4)
    for name in ("5-residual-gamma-0.9", "4-residual", "1-order-quantity"):
        cfg = train_config("cogol", 0, asdict(versioned(InventoryExperiment, name)))
        assert (cfg.vae.decoder_target, cfg.vae.decoder_channels, cfg.vae_updates_per_episode) == ("residual", None, 10)
    with pytest.raises(ValueError, match="'all' or 'calendar'"):
        InventoryLearning(decoder_reads="demand").vae_fields(names)


def test_protocols_whose_rules_are_the_same_share_one_rule_set():
    from lab.reproduce.inventory import rule_set

    sets = {name: rule_set(asdict(versioned(InventoryExperiment, name))) for name in InventoryExperiment.VERSIONS}
    assert {n for n, s in sets.items() if s == "1-sku"} == {n for n in sets if not n.endswith("-k3")}
    assert {n for n, s in sets.items() if s == "3-skus"} == {n for n in sets if n.endswith("-k3")}
    # a set-up the rules depend on gets its own folder: another lead time, another tuning budget
    assert rule_set(asdict(InventoryExperiment(env_kwargs={"lead_time": 3}))) == "1-sku_lead_time=3"
    tiny = rule_set(asdict(InventoryExperiment(tuning_episodes=16)))
    assert tiny.startswith("1-sku_") and tiny != rule_set(asdict(InventoryExperiment(tuning_episodes=32)))
    assert rule_set(asdict(InventoryExperiment(steps=5, seeds=(0,)))) == "1-sku"  # the agents' budget: not the rules'


def test_the_layout_keeps_each_protocol_and_each_variant_in_its_own_folder(tmp_path, monkeypatch):
    """`reproduce` runs an experiment into DIR/<name>/<protocol>/, a changed protocol into <protocol>+<changes>/,
    and hands the inventory its rule set's shared folder; operational settings keep the protocol's folder."""
    from lab.reproduce import experiments
    from lab.reproduce.results import write_result

    calls = []

    def fake_run(out, exp, **shared):
        calls.append((out, exp, shared))
        write_result(out, {"experiment": "fake", "version": exp.version})
        return {}

    for name in ("tracking", "inventory"):
        entry = experiments.EXPERIMENTS[name]
        monkeypatch.setitem(experiments.EXPERIMENTS, name, experiments.Experiment(entry.protocol, fake_run, entry.shared))
    folders = [experiments.reproduce("tracking", tmp_path, v, **given)[1] for v, given in (
        ("5-seeds", {}), (None, {}), ("10-seeds", {"workers": 8, "ray_address": "auto"}),
        ("10-seeds", {"steps": 400, "seeds": (0, 1)}), ("5-seeds", {"seeds": (0, 1, 2, 3, 4)}))]
    assert [f.relative_to(tmp_path).as_posix() for f in folders] == [
        "tracking/5-seeds", "tracking/confirmatory", "tracking/10-seeds", "tracking/10-seeds+seeds=0,1+steps=400",
        "tracking/5-seeds"]
    assert calls[2][1].workers == 8 and calls[3][1].steps == 400
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("fake.json")) == [
        "tracking/10-seeds+seeds=0,1+steps=400/fake.json", "tracking/10-seeds/fake.json", "tracking/5-seeds/fake.json",
        "tracking/confirmatory/fake.json"]
    _, out = experiments.reproduce("inventory", tmp_path, "4-residual-k3", env_kwargs={"num_skus": 3})
    assert out == tmp_path / "inventory/4-residual-k3" and calls[-1][1].env_kwargs["num_skus"] == 3
    assert calls[-1][2] == {"rules_dir": tmp_path / "inventory/rules/3-skus"}
    _, out = experiments.reproduce("inventory", tmp_path, "4-residual-k3", env_kwargs={"lead_time": 3})
    assert out == tmp_path / "inventory/4-residual-k3+lead_time=3"  # the protocol's num_skus kept, lead time added
    assert calls[-1][1].env_kwargs["num_skus"] == 3 and calls[-1][2]["rules_dir"].name == "3-skus_lead_time=3"
    with pytest.raises(ValueError, match="theory: its protocol has no steps"):
        experiments.reproduce("theory", tmp_path, steps=5)
    with pytest.raises(ValueError, match="unknown protocol 'nope'"):
        experiments.reproduce("inventory", tmp_path, "nope")


def test_the_protocols_decoder_and_kl_weight_reach_the_runs_with_a_vae():
    exp = asdict(versioned(CheetahExperiment, "300k-mixture"))
    cogol = train_config("cogol", 0, exp)
    assert cogol.vae.decoder == "mixture" and cogol.vae.kl_weight == 1.0
    assert train_config("situational", 0, exp).vae is None  # no VAE: the field stays the trainer's
    old = train_config("cogol", 0, asdict(versioned(CheetahExperiment, "60k")))
    assert old.vae.decoder == "gaussian" and old.vae.kl_weight == 0.3  # the first run's, as saved in its runs
    assert old.total_steps == 60_000
    # further VAE fields of a protocol reach its VAE runs too, over the decoder; a wrong one is refused
    more = asdict(versioned(CheetahExperiment, "300k-mixture", vae_fields={"reconstruction_steps": 16}))
    assert train_config("cogol", 0, more).vae.reconstruction_steps == 16
    assert train_config("cogol", 0, more).vae.decoder == "mixture" and cogol.vae.reconstruction_steps == 1
    assert train_config("situational", 0, more).vae is None
    with pytest.raises(ValueError, match="not a VAEConfig field"):
        train_config("cogol", 0, asdict(versioned(CheetahExperiment, "300k-mixture", vae_fields={"situation_dim": 3})))


def test_the_tracking_protocols_discount_reaches_every_run_and_the_first_protocol_keeps_its_own():
    from lab.reproduce import TrackingExperiment

    latest = asdict(versioned(TrackingExperiment, "10-seeds"))
    assert latest["seeds"] == tuple(range(10)) and latest["version"] == "10-seeds"
    for algo in ("situational", "cogol", "oracle"):
        assert train_config(algo, 0, latest).sac.gamma == 0.7
    assert train_config("cogol", 0, latest).vae is None  # KL and decoder: the trainer's (the paper's 1, gaussian)
    first = asdict(versioned(TrackingExperiment, "5-seeds"))
    cfg = train_config("cogol", 3, first)
    assert (cfg.sac.gamma, cfg.vae.kl_weight, cfg.seed, first["seeds"]) == (0.99, 0.3, 3, (0, 1, 2, 3, 4))
    validated = asdict(versioned(TrackingExperiment, "10-seeds-validated"))
    assert train_config("oracle", 0, validated).sac.gamma == 0.9 and validated["seeds"] == tuple(range(10))
    # an explicit SAC override (a test's tiny set-up, a diagnostic's variant) wins over the protocol's discount
    latest["train_overrides"] = {"sac": {"gamma": 0.5}}
    assert train_config("cogol", 0, latest).sac.gamma == 0.5


def test_every_experiment_prints_its_headline_from_each_committed_result():
    """`cogol reproduce NAME` ends by printing `EXPERIMENTS[NAME].lines(result)`: each experiment's own (the
    lost-sales ones once ended in a KeyError on the tracking table after writing their result)."""
    import json
    from pathlib import Path

    from lab.reproduce import EXPERIMENTS

    figures = Path(__file__).resolve().parents[1] / "lab" / "results"
    for name, entry in EXPERIMENTS.items():
        results = sorted(figures.glob(f"{name}/*/{name}.json"))
        assert results, f"no committed result of {name}"
        for path in results:
            lines = entry.lines(json.loads(path.read_text()))
            assert lines and all(isinstance(s, str) and s.strip() for s in lines), path
            assert not any("nan" in s for s in lines), (path, lines)
