"""lab/scripts/vae_check.py's settings, file names and table (its training is `decoder_check.train_and_check`'s)."""
import importlib.util
import json
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location("vae_check", Path(__file__).resolve().parents[1] / "lab" / "scripts" / "vae_check.py")
vae_check = importlib.util.module_from_spec(spec)
spec.loader.exec_module(vae_check)


def test_a_setting_names_the_channels_its_decoder_reads():
    assert vae_check.parse_setting("0.01,16,6000") == (0.01, 16, 6000)
    assert vae_check.parse_setting("0.01,16,6000,1-2") == (0.01, 16, 6000, (1, 2))
    assert vae_check.parse_setting("1,1,1500,none") == (1.0, 1, 1500, ())
    assert vae_check.name(0.01, 16, 6000) == "kl0.01_steps16_updates6500.json"  # the committed files' names
    assert vae_check.name(0.01, 16, 6000, (1, 2)) == "kl0.01_steps16_updates6500_reads1-2.json"
    assert vae_check.name(1, 1, 1500, ()) == "kl1_steps1_updates2000_readsnone.json"
    assert vae_check.name(1, 1, 1500, None, "level") == "kl1_steps1_updates2000_level.json"
    with pytest.raises(ValueError):
        vae_check.parse_setting("0.01,16")


def test_the_table_has_a_decoder_column_when_a_setting_names_its_channels(tmp_path):
    check = {"belief_separation": {"between_over_within": 2.0, "nearest_centroid_accuracy": 0.5, "belief_kl": 1.0},
             "jump": None, "rmse_decoder_mean": 4.0, "rmse_last_value": 4.2}
    for s in ((0.01, 1, 100), (0.01, 1, 100, (1, 2))):
        (tmp_path / vae_check.name(*s)).write_text(json.dumps({"gaussian": {"train": check, "test": check}}))
    plain = vae_check.tables(tmp_path, [(0.01, 1, 100)]).splitlines()
    assert "decoder reads" not in plain[0] and plain[2].startswith("| 0.01 | 1 | 600 | 2.00 |")
    both = vae_check.tables(tmp_path, [(0.01, 1, 100), (0.01, 1, 100, (1, 2))]).splitlines()
    assert both[2].startswith("| 0.01 | 1 | 600 | all of c | 2.00 |") and "| channels 1, 2 | 2.00 |" in both[3]
    assert all(r.count("|") == both[1].count("|") for r in both[1:])
