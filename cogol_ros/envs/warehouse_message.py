"""The sim's `warehouse` message after each day, shared by both inventory models (the seasonal warehouse and the
lost-sales problem): its terms and channel names. Its own module so that neither env module imports the other."""
from __future__ import annotations

WAREHOUSE_TERMS = ("sales", "demand", "lost_units", "arrived", "ordered", "on_hand")
"""The per-SKU terms of the sim's `warehouse` message after each day, in order (units; on_hand after the day)."""


def warehouse_names(num_skus: int) -> list[str]:
    """`sales.sku0 .. sales.sku{k-1}, demand.sku0, ..., on_hand.sku{k-1}`: term-major."""
    return [f"{term}.sku{i}" for term in WAREHOUSE_TERMS for i in range(num_skus)]
