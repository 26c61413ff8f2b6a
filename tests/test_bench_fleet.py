"""bench/bench_fleet.py: one tiny run of the whole benchmark as a process (the stack twice, the loop, the backtest);
its last line is the JSON with the issue's keys (no timing is asserted: a benchmark, not a timed test)."""
import json
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
def test_a_tiny_run_prints_the_figures_as_its_last_line():
    env = dict(os.environ, ROS_DOMAIN_ID=str(random.SystemRandom().randint(1, 101)))
    run = subprocess.run([sys.executable, str(REPO / "bench" / "bench_fleet.py"), "--series", "40", "--warehouses", "2",
                          "--days", "4", "--baseline-series", "10", "--loop-series", "10", "--loop-days", "2",
                          "--backtest-series", "20", "--backtest-days", "15"], cwd=REPO, env=env, capture_output=True,
                         text=True, timeout=280)
    assert run.returncode == 0, run.stderr[-3000:]
    r = json.loads(run.stdout.strip().splitlines()[-1])
    assert {"step_ms_10k", "ratio_vs_loop", "backtest_s_10k_730", "rss_mb_per_1k_series", "loop_ms_per_day",
            "agent_step_p50_ms"} <= set(r)
    assert (r["series"], r["days"], r["backtest_series"], r["backtest_days"], r["loop_series"]) == (40, 4, 20, 15, 10)
    assert r["step_ms_10k"] > 0 and r["ratio_vs_loop"] == pytest.approx(r["loop_ms_per_day"] / r["step_ms_10k"])
    assert set(r["rss_mb_by_process"]) == {"fleet_agent", "sim_node"}
