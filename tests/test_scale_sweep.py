"""lab/scripts/scale_sweep.py on a tiny configuration: its rows, paired differences and resumability."""
import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _script():
    spec = importlib.util.spec_from_file_location("scale_sweep", ROOT / "lab/scripts/scale_sweep.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_tiny_sweep_writes_rows_and_resumes(tmp_path):
    sweep = _script()
    args = ["--out", str(tmp_path), "--families", "poisson", "--means", "6", "--leads", "1", "12",
            "--trajectories", "3", "--periods", "250", "--agent", "same=cogol_ros/assets/lost_sales_estimated.json"]
    assert sweep.main(args) == 0
    doc = json.loads((tmp_path / "scale_sweep.json").read_text())
    short = doc["problems"]["poisson-m6-L1"]["horizons"]["200"]
    assert short["cbs-true"]["relative"] == 1.0
    assert {"estimated-cbs", "estimated-cbs-offline", "online-km-cbs", "online-km-cbs-offline"} <= set(short)
    assert short["estimated-cbs - online-km-cbs"]["ci95"] is not None
    assert "online-km-cbs" not in doc["problems"]["poisson-m6-L12"]["horizons"]["200"]  # its pipeline ends at 10
    # a rule file run through the agent path on the same demand earns what the batch rule earns
    assert short["same - estimated-cbs"]["mean"] == 0.0
    doc["problems"]["poisson-m6-L1"]["marker"] = 1
    (tmp_path / "scale_sweep.json").write_text(json.dumps(doc))
    assert sweep.main(args) == 0
    assert json.loads((tmp_path / "scale_sweep.json").read_text())["problems"]["poisson-m6-L1"]["marker"] == 1


def test_adapt_check_writes_its_summary(tmp_path):
    spec = importlib.util.spec_from_file_location("adapt_check", ROOT / "lab/scripts/adapt_check.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    assert mod.main(["--out", str(tmp_path), "--episodes", "1"]) == 0
    doc = json.loads((tmp_path / "adapt_check.json").read_text())
    assert set(doc["summary"]["policies"]) == {"lost_sales_scaled", "adapted", "lost_sales_estimated"}
    assert doc["summary"]["paired"]["adapted"]["unit"] == "sku"
    assert not (tmp_path / "adapted.safetensors").exists()  # a checkpoint is regenerated, not kept
