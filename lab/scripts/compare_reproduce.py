"""CI-sized reproduce runs (tracking, cheetah, inventory) -> one JSON of their tables, to compare before/after a refactor."""
import json, sys
from pathlib import Path
out = Path(sys.argv[1]); out.mkdir(parents=True, exist_ok=True)
from lab.reproduce import TrackingExperiment, run_tracking, CheetahExperiment, run_cheetah, InventoryExperiment, run_inventory
TINY = {"num_envs": 2, "learning_starts": 200, "vae_pretrain_steps": 5, "vae_updates_per_episode": 1,
        "num_offline_per_z": 2, "sac": {"batch_size": 16}}
res = {}
r = run_tracking(out / "t", TrackingExperiment(seeds=(0, 1), algos=("situational", "cogol"), steps=400, eval_episodes=2, workers=1, train_overrides=TINY, hidden=(16, 16)))
res["tracking"] = [x["per_z"] for x in r["runs"]]
r = run_cheetah(out / "c", CheetahExperiment(seeds=(0,), steps=400, eval_episodes=2, workers=1, hidden=(16, 16), train_overrides=TINY))
res["cheetah"] = [x.get("per_z") for x in r["runs"]]
r = run_inventory(out / "i", InventoryExperiment(seeds=(0,), algos=("situational", "cogol"), steps=400, eval_episodes=4, workers=1, history_episodes=4, offline_per_z=2, tuning_episodes=16, hidden=(16, 16), train_overrides=TINY))
res["inventory"] = r["table"]
(out / "summary.json").write_text(json.dumps(res, indent=1, sort_keys=True, default=str))
print("done")
