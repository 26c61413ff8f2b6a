"""The 16 lost-sales instances of Lyu, Zhang & Xin (2024), and the published figures we check against.

Instances: h = 1, p in {5, 10}, L in {1, 3, 5, 7}, demand Poisson or geometric (on 0, 1, ...) with mean 10;
ids `p{p}-L{L}-{family}`. They are the "online" instances of TED (Temizoz et al., arXiv 2411.00515, EJOR 2026)
Table 2, in TED's order online-000 .. online-015 (`TED_ORDER`).

Published figures, each with where it was read (the values are transcriptions, quoted as they are):

- `PUBLISHED_ONLINE[id][T]`: mean profit per period over the first T periods (cold start, censored demand)
  of the best of the six online-learning methods of Lyu, Zhang & Xin (2024, Operations Research 72(4),
  doi 10.1287/opre.2022.0273, Tables 5 and 6) as TED Table 2 reports it (arXiv 2411.00515v3, page 27),
  rounded to 0.1; read from `envs/lost_sales/cases/online_reference.json` of the repository
  tarkantemizoz/train-estimate-decide (which records one discrepancy: p10-L3-geometric at T = 500, TED 65.5
  against 65.0 in Lyu's table; TED's value is kept here, as there).
- `PUBLISHED_GC_LSN_E`: TED's own network (GC-LSN-E) in the same table and file.
- `TED_REPRODUCTION`: what the same repository's `docs/evaluation.md` reports for BS and CBS tuned with the
  true parameters on these 16 instances with known parameters (1000 trajectories x 5000 periods after 100 of
  warm-up): mean cost over the 16, BS 19.255 and CBS 18.241, and on online-012 (p10-L1-geometric) BS 29.461,
  CBS 29.194; and its tuned levels (`envs/lost_sales/cases/benchmark_parameters.csv`). These are a public
  reproduction's figures, not numbers printed in the papers: no per-instance long-run BS or CBS cost of
  these 16 instances was found in a source we could read (TED Table 2 gives online profits only; Lyu's
  Tables 5 and 6 were not reachable).
- `ZIPKIN_2008`: Zipkin, "Old and new methods for lost-sales inventory systems", Operations Research 56(5),
  2008, Table 3(a): Poisson demand of mean 5, h = 1, p = 4, L = 4, long-run average costs (optimal 4.73,
  myopic 5.06, myopic-2 4.82, standard vector base-stock 5.83, better vector base-stock 4.80), as transcribed
  in `src/problems/lost_sales/vanilla/literature/references.rs` of the repository NimaMan/invman. Its
  "standard vector base-stock" is Morton's vector policy, not the base-stock policy of this module's rules.
"""
from __future__ import annotations

from dataclasses import dataclass

from cogol_ros.envs.demand_families import DemandModel

HOLDING_COST = 1.0
MEAN_DEMAND = 10.0
HORIZONS = (200, 500, 1000, 2000)


@dataclass(frozen=True)
class Instance:
    """One lost-sales instance: its demand, lead time and costs."""

    family: str
    penalty: float
    lead_time: int
    mean: float = MEAN_DEMAND
    holding: float = HOLDING_COST

    @property
    def id(self) -> str:
        return f"p{self.penalty:g}-L{self.lead_time}-{self.family}"

    @property
    def demand(self) -> DemandModel:
        return DemandModel.stationary(self.family, self.mean)


TED_ORDER = tuple(Instance(fam, p, lt) for p in (5.0, 10.0) for fam in ("poisson", "geometric") for lt in (1, 3, 5, 7))
"""online-000 .. online-015 of TED Table 2."""
INSTANCES = {inst.id: inst for inst in TED_ORDER}


def instance(instance_id: str) -> Instance:
    if instance_id not in INSTANCES:
        raise ValueError(f"unknown lost-sales instance {instance_id!r}; known: {', '.join(INSTANCES)}")
    return INSTANCES[instance_id]


def _by_id(rows: list[tuple[float, float, float, float]]) -> dict[str, dict[int, float]]:
    return {inst.id: dict(zip(HORIZONS, row)) for inst, row in zip(TED_ORDER, rows)}


PUBLISHED_ONLINE = _by_id([
    (41.9, 42.6, 42.9, 43.1), (40.2, 41.2, 41.6, 41.8), (38.6, 40.2, 40.8, 41.1), (36.7, 39.1, 40.0, 40.5),
    (26.7, 27.2, 27.3, 27.5), (24.1, 24.9, 25.2, 25.5), (22.7, 23.8, 24.3, 24.6), (21.0, 22.7, 23.7, 24.2),
    (89.4, 90.3, 90.8, 91.0), (86.5, 87.8, 88.4, 88.8), (84.2, 86.3, 87.2, 87.9), (82.5, 85.5, 86.7, 87.3),
    (69.4, 69.7, 69.9, 69.9), (64.1, 65.5, 65.1, 65.4), (61.0, 62.6, 63.1, 63.5), (58.2, 60.3, 61.2, 61.9),
])
PUBLISHED_GC_LSN_E = _by_id([
    (42.7, 43.1, 43.2, 43.3), (41.6, 42.1, 42.3, 42.5), (40.7, 41.5, 41.8, 42.0), (39.9, 41.1, 41.6, 41.8),
    (27.2, 27.5, 27.7, 27.8), (25.5, 25.8, 26.0, 26.1), (24.7, 25.3, 25.6, 25.8), (23.8, 24.7, 25.0, 25.2),
    (91.1, 91.6, 91.8, 91.9), (88.4, 89.5, 89.9, 90.1), (86.6, 88.2, 88.8, 89.2), (85.0, 87.3, 88.2, 88.6),
    (68.1, 69.0, 69.6, 69.9), (64.4, 65.6, 66.2, 66.6), (62.4, 63.8, 64.6, 65.0), (60.4, 62.4, 63.4, 63.9),
])
PUBLISHED_SOURCE = ("TED (Temizoz et al., arXiv 2411.00515v3) Table 2: best of Lyu, Zhang & Xin (2024) Tables 5-6; "
                    "read from tarkantemizoz/train-estimate-decide envs/lost_sales/cases/online_reference.json")

TED_LEVELS = {inst.id: levels for inst, levels in zip(TED_ORDER, [
    (23, 24, 11), (42, 43, 10), (60, 62, 10), (78, 83, 9), (27, 28, 12), (41, 45, 9), (54, 62, 8), (66, 82, 7),
    (25, 25, 13), (45, 46, 11), (65, 67, 10), (84, 86, 10), (35, 36, 17), (53, 56, 12), (70, 75, 10), (85, 95, 9),
])}
"""id -> (BS level, CBS level, CBS cap) tuned by tarkantemizoz/train-estimate-decide
(envs/lost_sales/cases/benchmark_parameters.csv)."""
TED_REPRODUCTION = {
    "mean_bs_cost": 19.255, "mean_cbs_cost": 18.241,
    "p10-L1-geometric": {"bs_cost": 29.461, "cbs_cost": 29.194},
    "source": "tarkantemizoz/train-estimate-decide docs/evaluation.md, 'Reference results' (known parameters, "
              "1000 trajectories x 5000 periods after 100 of warm-up)",
}
ZIPKIN_2008 = {
    "instance": Instance("poisson", 4.0, 4, mean=5.0),
    "optimal": 4.73, "myopic": 5.06, "myopic_2": 4.82,
    "standard_vector_base_stock": 5.83, "better_vector_base_stock": 4.80,
    "source": "Zipkin (2008), Operations Research 56(5):1256-1263, Table 3(a), Poisson mean 5, p = 4, L = 4; as "
              "transcribed in NimaMan/invman src/problems/lost_sales/vanilla/literature/references.rs",
}


def stack_env_kwargs(inst: Instance, periods: int) -> dict:
    """The env_kwargs of the lost_sales env that run `inst` as a warehouse in the node stack (or any env of it):
    censored sales, its L, p, h, `periods` per episode (cold start)."""
    return {"observation": "censored", "lead_time": int(inst.lead_time),
            "lost_sales_penalty": float(inst.penalty), "holding_cost": float(inst.holding), "episode_length": int(periods)}


def z_row(inst: Instance) -> list[float]:
    """The instance's demand process as the env's z row (`lost_sales_env.z_of`)."""
    from cogol_ros.envs.lost_sales_env import z_of

    return [float(v) for v in z_of(inst.demand)]
