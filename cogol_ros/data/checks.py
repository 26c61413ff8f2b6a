"""Value checks of situation data read from a file: every channel within the range its env declares.

A file can hold finite numbers that are still impossible situations: a demand of -30, a calendar at
(cos, sin) = (5, 7), a calendar that stays on one day. Each env module declares, beside its spec, what
its situation values may be (plain data, read here; an env without a declaration has no checks):

* `SITUATION_RANGES`: {fnmatch pattern of channel names: (low, high)}, inclusive, +-inf for no bound
  (inventory: `demand_*` in [0, inf)).
* `UNIT_CIRCLES`: ((cos channel, sin channel), ...): pairs that encode an angle, so
  |sqrt(cos^2 + sin^2) - 1| <= `CIRCLE_TOLERANCE` (inventory's calendar, tracking's target).
* `ADVANCING_CIRCLES`: those pairs among them that must move forward within every sequence of two or
  more steps (a calendar advances a day per step): at least one step whose angle change, wrapped to
  (-pi, pi], exceeds `ADVANCE_TOLERANCE`.

Data tagged with a registered env gets that env's rules; data without one gets the rules of every
registered env whose channels it has (a CSV with demand_0, calendar_cos, calendar_sin is checked as inventory data).
`check_values` raises `SituationDataError` naming the file and the row of the first bad value.
"""
from __future__ import annotations

import fnmatch
import importlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from cogol_ros.data.situations import SituationData, SituationDataError
from cogol_ros.envs import ENVS

CIRCLE_TOLERANCE = 1e-3
"""Largest |radius - 1| of a unit-circle pair: room for values a log rounded to 4 decimals, none for (5, 7)."""
ADVANCE_TOLERANCE = 1e-3
"""Radians a calendar must move forward in at least one step of a sequence (a day is 2 pi / 366 = 0.017)."""

Locate = Callable[[int, "int | None"], "tuple[int | None, str]"]
"""(sequence i, step t or None for the whole sequence) -> (1-based line of the file or None, words for it)."""


@dataclass(frozen=True)
class ValueRules:
    """The checks that apply to one channel list, resolved from the env declarations."""

    ranges: tuple[tuple[int, float, float], ...] = ()
    """(channel index, low, high)."""
    circles: tuple[tuple[int, int], ...] = ()
    """(cos index, sin index) on the unit circle."""
    advancing: tuple[tuple[int, int], ...] = ()
    """(cos index, sin index) that must move forward within every sequence."""


def _declarations(env: str | None) -> list[object]:
    names = [env] if env in ENVS else sorted(ENVS)
    return [importlib.import_module(ENVS[n][1]) for n in names]


def rules_for(channel_names: tuple[str, ...], env: str | None) -> ValueRules:
    """The rules of `env` (None or an unregistered name: of every registered env) for the channels present."""
    index = {n: j for j, n in enumerate(channel_names)}
    ranges: dict[int, tuple[float, float]] = {}
    circles: list[tuple[int, int]] = []
    advancing: list[tuple[int, int]] = []
    for mod in _declarations(env):
        for pattern, (low, high) in getattr(mod, "SITUATION_RANGES", {}).items():
            for name in (n for n in channel_names if fnmatch.fnmatchcase(n, pattern)):
                ranges.setdefault(index[name], (float(low), float(high)))
        for attr, out in (("UNIT_CIRCLES", circles), ("ADVANCING_CIRCLES", advancing)):
            for cos, sin in getattr(mod, attr, ()):
                if cos in index and sin in index and (index[cos], index[sin]) not in out:
                    out.append((index[cos], index[sin]))
    return ValueRules(tuple((j, lo, hi) for j, (lo, hi) in sorted(ranges.items())), tuple(circles), tuple(advancing))


def _first(mask: np.ndarray) -> tuple[int, int] | None:
    """(i, t) of the first True of an (M, T) mask in sequence-then-step order."""
    flat = np.flatnonzero(mask)
    return None if flat.size == 0 else tuple(int(v) for v in np.unravel_index(flat[0], mask.shape))


def _valid(low: float, high: float) -> str:
    if high == np.inf:
        return f">= {low:g}"
    return f"<= {high:g}" if low == -np.inf else f"in [{low:g}, {high:g}]"


def check_values(data: SituationData, path: object = None, locate: Locate | None = None) -> None:
    """Raise `SituationDataError` at the first value outside its env's declared range, the first unit-circle
    pair off the circle (sequence-then-step order), or the first sequence whose calendar never advances.
    `locate` turns (sequence, step) into the file's line and words; default "sequence i, step t"."""
    if locate is None:
        def locate(i, t):
            return None, f"sequence {i}" + ("" if t is None else f", step {t}")
    rules = rules_for(data.channel_names, data.env)
    seq, names = data.sequences, data.channel_names
    found: list[tuple[tuple[int, int], str]] = []
    for j, low, high in rules.ranges:
        hit = _first((seq[:, :, j] < low) | (seq[:, :, j] > high))
        if hit is not None:
            found.append((hit, f"{names[j]} is {float(seq[hit][j])!r}; valid values are {_valid(low, high)}"))
    for jc, js in rules.circles:
        radius = np.hypot(seq[:, :, jc], seq[:, :, js])
        hit = _first(~(np.abs(radius - 1.0) <= CIRCLE_TOLERANCE))
        if hit is not None:
            c, s = float(seq[hit][jc]), float(seq[hit][js])
            found.append((hit, f"({names[jc]}, {names[js]}) = ({c!r}, {s!r}) is off the unit circle: radius "
                               f"{radius[hit]:.6g}, allowed 1 +- {CIRCLE_TOLERANCE:g}"))
    if found:
        (i, t), message = min(found, key=lambda f: f[0])
        row, where = locate(i, t)
        raise SituationDataError(f"{where}: {message}", path, row)
    if data.length < 2:
        return
    for jc, js in rules.advancing:
        angle = np.arctan2(seq[:, :, js], seq[:, :, jc])
        step = np.angle(np.exp(1j * np.diff(angle, axis=1)))  # wrapped to (-pi, pi]
        frozen = np.flatnonzero(~np.any(step > ADVANCE_TOLERANCE, axis=1))
        if frozen.size:
            i = int(frozen[0])
            row, where = locate(i, None)
            raise SituationDataError(
                f"{where}: the calendar ({names[jc]}, {names[js]}) never advances over its {data.length} steps "
                f"(no step moves it forward by more than {ADVANCE_TOLERANCE:g} rad; it starts at angle "
                f"{angle[i, 0]:.6g} rad): a calendar moves a day per step", path, row)
