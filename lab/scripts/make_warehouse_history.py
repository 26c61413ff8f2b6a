"""Write cogol_ros/assets/warehouse_history.csv: a warehouse's demand export (date, sku, quantity), 3 SKUs, 2 years.

The demand is the inventory env's own process (`cogol_ros.envs.inventory.DemandProcess`, 3 SKUs sharing
the pattern "ice cream, strong", the first of the env's test_extrap set) with seed 0, started on its
calendar day 0 on 1 January 2024 and run for 731 days (2024 is a leap year, 2025 is not), rounded to
whole units as a warehouse counts them, one row per (date, SKU) sorted by date and SKU.
`cogol situations from-history cogol_ros/assets/warehouse_history.csv --env inventory --out OUT.npz` turns it
back into situation sequences.

    .venv/bin/python lab/scripts/make_warehouse_history.py [--out PATH]
"""
from __future__ import annotations

import argparse
import csv
import datetime as dt
from pathlib import Path

import numpy as np

from cogol_ros.envs.inventory import (Z_TEST_EXTRAP, DemandProcess, calendar_channels, seasonal_mean,
                                      stationary_variance)

SKUS = ("ice-cone", "ice-stick", "ice-tub")
Z = Z_TEST_EXTRAP[0]
START = dt.date(2024, 1, 1)
DAYS = 731
SEED = 0
OUT = Path(__file__).resolve().parents[2] / "cogol_ros" / "assets" / "warehouse_history.csv"


def demand(days: int = DAYS, seed: int = SEED) -> np.ndarray:
    """(days, 3) daily demand of the process, its calendar starting at day 0; before rounding."""
    rng = np.random.default_rng(seed)
    process = DemandProcess(len(SKUS))
    z = np.array([Z])
    v = stationary_variance(z)[:, None]
    x = np.sqrt(v) * rng.standard_normal((1, len(SKUS)))  # stationary start, as DemandProcess.initial draws it
    day0 = np.zeros(1)
    c = np.concatenate([seasonal_mean(z, day0)[:, None] * np.exp(x - v / 2), calendar_channels(day0)], axis=-1)
    out = np.empty((days, len(SKUS)))
    for t in range(days):
        out[t] = c[0, :len(SKUS)]
        c = process.step(c, z, rng)
    return out


def rows(days: int = DAYS, seed: int = SEED) -> list[tuple[str, str, int]]:
    """(ISO date, SKU, whole units) sorted by date, then SKU."""
    units = np.rint(demand(days, seed)).astype(np.int64)
    return [((START + dt.timedelta(days=t)).isoformat(), sku, int(units[t, j]))
            for t in range(days) for j, sku in enumerate(SKUS)]


def write(path: Path = OUT, days: int = DAYS, seed: int = SEED) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["date", "sku", "quantity"])
        w.writerows(rows(days, seed))
    return path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=OUT)
    path = write(p.parse_args().out)
    print(f"wrote {DAYS} days x {len(SKUS)} SKUs to {path}")


if __name__ == "__main__":
    main()
