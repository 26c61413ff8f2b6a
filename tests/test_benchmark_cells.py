"""lab/scripts/benchmark_cells.py on a tiny configuration: the counting of the 64 benchmark cells, resumable."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

from lab.reproduce.lost_sales import Z95

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(300)
def test_a_tiny_run_counts_cells_against_the_published_figures_and_resumes(tmp_path):
    cmd = [sys.executable, "lab/scripts/benchmark_cells.py", "--agent",
           "rule=cogol_ros/assets/lost_sales_cbs.json", "--trajectories", "20", "--instances", "p10-L3-geometric",
           "--out", str(tmp_path)]
    first = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert first.returncode == 0, first.stderr[-2000:]
    got = json.loads((tmp_path / "cells.json").read_text())["agents"]["rule"]
    assert got["instances"] == 1 and got["cells"] == 4 and got["trajectories"] == 20
    cells = got["per_instance"]["p10-L3-geometric"]
    assert sorted(cells, key=int) == ["200", "500", "1000", "2000"]
    for c in cells.values():
        # the shipped CBS of this very instance, tuned with its true demand, earns about CBS-true's profit
        assert 0.9 < c["relative_to_cbs_true"] < 1.1 and c["se"] > 0
        assert c["above_published"] == (c["mean"] - Z95 * c["se"] > c["published_online"])
    assert got["cells_above_published"] == sum(c["above_published"] for c in cells.values())
    again = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=280)
    assert again.returncode == 0 and "p10-L3-geometric:" not in again.stdout  # scored parts are reused
