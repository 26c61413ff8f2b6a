"""Named protocols (`versioned`, `cogol reproduce NAME --protocol`) and the protocol's VAE fields: an
earlier protocol stays runnable by name, so each figure's command reproduces it, and the decoder and KL
weight a protocol fixes reach every run that has a VAE (and only those)."""
from dataclasses import asdict

import pytest

from cogol_ros.reproduce import CheetahExperiment, InventoryExperiment
from cogol_ros.reproduce.runs import train_config, versioned


def test_the_latest_protocol_is_the_class_default_and_earlier_ones_are_named():
    latest = versioned(CheetahExperiment)
    assert latest == CheetahExperiment() and latest.version == CheetahExperiment.LATEST
    old = versioned(CheetahExperiment, "60k", seeds=(0,))
    assert (old.steps, old.kl_weight, old.decoder, old.version, old.seeds) == (60_000, 0.3, None, "60k", (0,))
    with pytest.raises(ValueError, match="unknown protocol 'nope'; known: 60k, 300k-mixture"):
        versioned(CheetahExperiment, "nope")


def test_an_experiment_without_named_protocols_refuses_a_name():
    assert versioned(InventoryExperiment, steps=10).steps == 10
    with pytest.raises(ValueError, match="one protocol only"):
        versioned(InventoryExperiment, "v1")


def test_the_protocols_decoder_and_kl_weight_reach_the_runs_with_a_vae():
    exp = asdict(versioned(CheetahExperiment))
    cogol = train_config("cogol", 0, exp)
    assert cogol.vae.decoder == "mixture" and cogol.vae.kl_weight == 1.0
    assert train_config("situational", 0, exp).vae is None  # no VAE: the field stays the trainer's
    old = train_config("cogol", 0, asdict(versioned(CheetahExperiment, "60k")))
    assert old.vae.decoder == "gaussian" and old.vae.kl_weight == 0.3  # the first run's, as saved in its runs
    assert old.total_steps == 60_000


def test_the_tracking_protocols_discount_reaches_every_run_and_the_first_protocol_keeps_its_own():
    from cogol_ros.reproduce import TrackingExperiment

    latest = asdict(versioned(TrackingExperiment))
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
