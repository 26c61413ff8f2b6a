"""`cogol report BAG --out DIR`: what a recorded run did, from its rosbag2 bag alone (no ROS, no checkpoint).

The bag's topics follow the contract (msgs_doc/): `state`, `situation`, `action`, `reward`, `belief` (JointState,
the step stamp in `header.stamp`, the episode tag in `header.frame_id`), `episode` (JSON begin/end events) and,
optionally, `action_cmd`. Topic names are resolved as `cogol_ros.deploy.bag.resolve_topic` does (a recording under a
namespace works). Per episode (one tag) the report gives:

* `return`: the sum of the recorded rewards (the `reward` channel), beside the end event's `return`;
* `safe_actions`: the end event's count (an int, or counts by source such as {"sim": n, "policy": m}; both
  forms are read), beside what the bag shows: actions the policy marked safe (`<tag>|safe:<reason>`) and
  states no recorded action answers;
* `latency_ms` p50/p99: for each action, the receive (log) time of the action minus the log time of the state
  it answers (the action's header stamp equals the state's), i.e. state -> recorder vs action -> recorder;
* what the env's section adds (its adapter's `report_section`, a `ReportSection`: `cogol_ros.deploy.report_sections`
  has tracking's angles and belief, inventory's rebuilt days and warehouse KPIs), and its detail row of the figure.

The env is the one the begin events name, else the one whose channel names the topics carry (`detect_env`). A
topic the bag lacks omits what needs it, and the report says so (`missing`, `notes`, and the figure's panel); a
bag with no contract topic at all, or whose messages break the layouts, is a `ReportError`.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from cogol_ros.deploy.bag import PathLike, bag_topics, iter_messages, resolve_topic
from cogol_ros.deploy.contract import ContractError, by_name, parse_episode_event, split_tag, stamp_to_ns
from cogol_ros.envs import ENVS, adapter, get_spec, resolve_env
from cogol_ros.envs.adapters import load

TOPICS = ("state", "situation", "action", "action_cmd", "reward", "belief", "episode")
STEP_TOPICS = ("state", "situation", "action", "reward", "belief")
"""The JointState topics, keyed per episode tag and step stamp."""
PLOT_EPISODES = 3
"""Episodes drawn in the figure's detail rows by default (the JSON has them all)."""


class ReportError(ValueError):
    """A bag the report cannot read: no contract topic, an unknown layout, a message that breaks it."""


@dataclass
class _Msg:
    log_ns: int
    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
    mark: str | None = None
    """The safe-action reason of an action the policy marked (`<tag>|safe:<reason>`)."""


@dataclass
class Episode:
    tag: str
    first_log_ns: int
    topics: dict[str, dict[int, _Msg]] = field(default_factory=lambda: {t: {} for t in STEP_TOPICS})
    begin: dict | None = None
    end: dict | None = None


def _percentiles_ms(values_ns: Sequence[int]) -> dict[str, Any]:
    if not values_ns:
        return {"p50": None, "p99": None, "n": 0}
    v = np.asarray(values_ns, dtype=np.float64) * 1e-6
    return {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99)), "n": int(v.size)}


def read_bag(path: PathLike) -> tuple[dict[str, str | None], list[Episode], list[np.ndarray], dict[str, int]]:
    """({contract topic: bag topic or None}, episodes in order of appearance, action_cmd data in log order, {topic:
    messages left out because they carry no episode tag}). The stack tags every step message with its episode
    (header.frame_id); one without a tag was published by something else (`ros2 topic pub` by hand, a test tool)
    and belongs to no episode: counting it into one would make an `<untagged>` episode of it, and pairing its
    stamp (0 by default) with another such message a latency of anything, negative included."""
    try:
        available = bag_topics(path)
    except Exception as e:  # rosbags' own errors: no such bag, no metadata, not rosbag2
        raise ReportError(f"not a readable rosbag2 bag ({e})") from None
    try:
        resolved = {t: resolve_topic(available, t) for t in TOPICS}
    except ValueError as e:
        raise ReportError(f"{path}: {e}") from None
    present = {t: b for t, b in resolved.items() if b is not None}
    if not any(t in present for t in STEP_TOPICS):
        raise ReportError(f"{path}: the bag has none of the contract's topics {', '.join(STEP_TOPICS)}; "
                          f"its topics: {', '.join(sorted(available)) or 'none'}")
    expected_type = {t: "sensor_msgs/msg/JointState" for t in STEP_TOPICS}
    expected_type.update(episode="std_msgs/msg/String", action_cmd="std_msgs/msg/Float64MultiArray")
    for t, b in present.items():
        if available[b][0] != expected_type[t]:
            raise ReportError(f"{path}: topic {b} has type {available[b][0]}, the contract's {t} is {expected_type[t]}")
    key = {b: t for t, b in present.items()}
    episodes: dict[str, Episode] = {}
    cmds: list[np.ndarray] = []
    counts = {t: 0 for t in present}
    untagged: dict[str, int] = {}

    def episode(tag: str, log_ns: int) -> Episode:
        if tag not in episodes:
            episodes[tag] = Episode(tag, log_ns)
        return episodes[tag]

    for m in iter_messages(path, list(present.values())):
        t = key[m.topic]
        i = counts[t]
        counts[t] += 1
        where = f"{path}: {m.topic} message {i}"
        if t == "episode":
            try:
                ev = parse_episode_event(m.msg.data)
            except ContractError as e:
                raise ReportError(f"{where}: {e}") from None
            ep = episode(str(ev["episode"]), m.timestamp)
            setattr(ep, ev["event"], ev)
            continue
        if t == "action_cmd":
            cmds.append(np.asarray(m.msg.data, dtype=np.float64))
            continue
        h = m.msg.header
        tag, mark = split_tag(h.frame_id) if t == "action" else (h.frame_id, None)
        if not tag:
            untagged[t] = untagged.get(t, 0) + 1
            continue
        stamp = stamp_to_ns(h.stamp.sec, h.stamp.nanosec)
        rec = _Msg(m.timestamp, stamp, tuple(str(n) for n in m.msg.name), np.asarray(m.msg.position, np.float64),
                   np.asarray(m.msg.velocity, np.float64), np.asarray(m.msg.effort, np.float64), mark)
        per_stamp = episode(tag, m.timestamp).topics[t]
        if stamp not in per_stamp:  # a repeated stamp (a second action for one state) keeps the first
            per_stamp[stamp] = rec
    ordered = sorted(episodes.values(), key=lambda e: e.first_log_ns)
    # begin events come first when the recorder heard them; an episode seen only through its events is kept
    return resolved, ordered, cmds, untagged


# -- the environment -----------------------------------------------------------------------------------

def _first_names(episodes: list[Episode], topic: str) -> tuple[str, ...] | None:
    for ep in episodes:
        for msg in ep.topics[topic].values():
            return msg.names
    return None


def detect_env(episodes: list[Episode]) -> tuple[str, dict]:
    """(env name, env_kwargs) from the begin events ("env", "env_kwargs") or else the topic names: the env whose
    adapter's `kwargs_from_names` takes them, or whose default layout they are."""
    events = [ep.begin for ep in episodes if ep.begin is not None]
    named = {e["env"] for e in events if isinstance(e.get("env"), str)}
    kwargs = next((dict(e["env_kwargs"]) for e in events if isinstance(e.get("env_kwargs"), dict)), {})
    if len(named) > 1:
        raise ReportError(f"the episode events name several environments: {sorted(named)}")
    names = tuple(_first_names(episodes, t) for t in ("state", "situation", "action"))
    if named:
        env = named.pop()
        if env not in ENVS:
            raise ReportError(f"the episode events name environment {env!r}; known: {', '.join(sorted(ENVS))}")
        try:
            env, kwargs = resolve_env(env, kwargs)  # a bag of before: env inventory, env_kwargs model=lost_sales
        except ValueError as e:
            raise ReportError(str(e)) from None
    else:
        found = [n for n in ENVS if _names_kwargs(n, *names) is not None]
        if len(found) != 1:
            raise ReportError(f"cannot tell the environment from the topic names (state {names[0]}, situation "
                              f"{names[1]}{'; they fit ' + ', '.join(found) if found else ''}) and no episode "
                              "event names it")
        env = found[0]
    for k, v in (_names_kwargs(env, *names) or {}).items():
        if k in kwargs and kwargs[k] != v:
            raise ReportError(f"the episode event's env_kwargs say {k}={kwargs[k]!r} but the topic names give {v!r}")
        kwargs[k] = v
    try:
        get_spec(env, **kwargs)
    except (TypeError, ValueError) as e:
        raise ReportError(f"environment {env} with {kwargs}: {e}") from None
    return env, kwargs


def _names_kwargs(env: str, state, situation, action) -> dict | None:
    """The env_kwargs that a recording's names imply for `env`, or None when they are not its names."""
    hook = adapter(env).kwargs_from_names
    if hook is not None:
        return hook(state, situation, action)
    if state is None and situation is None and action is None:
        return None
    from cogol_ros.deploy.contract import layout

    lay = layout(env)
    ok = all(got is None or set(got) == set(want) for got, want in
             ((state, lay.joints), (situation, lay.situation_names), (action, lay.action_joints)))
    return {} if ok else None


def vectors(ep: Episode, topic: str, expected: Sequence[str], part: str, stamps: Sequence[int]) -> np.ndarray:
    """The `part` values ("position", "velocity", "effort") of `topic` at `stamps`, by name in `expected` order."""
    out = []
    for s in stamps:
        msg = ep.topics[topic][s]
        try:
            out.append(by_name(expected, msg.names, getattr(msg, part), f"{topic} ({ep.tag!r}, stamp {s})"))
        except ContractError as e:
            raise ReportError(str(e)) from None
    return np.asarray(out, dtype=np.float64).reshape(len(stamps), len(expected))


# -- per episode ---------------------------------------------------------------------------------------

def _safe_actions(ep: Episode, steps: list[int]) -> dict[str, Any]:
    out: dict[str, Any] = {"safe_actions": None, "safe_actions_by": None}
    end = ep.end or {}
    count, by = end.get("safe_actions"), end.get("safe_actions_by")
    if isinstance(count, dict):
        by = count
        count = sum(int(v) for v in count.values())
    if isinstance(count, (int, float)) and not isinstance(count, bool):
        out["safe_actions"] = int(count)
    if isinstance(by, dict):
        out["safe_actions_by"] = {str(k): int(v) for k, v in by.items()}
        if out["safe_actions"] is None:
            out["safe_actions"] = sum(out["safe_actions_by"].values())
    actions = ep.topics["action"]
    marked: dict[str, int] = {}
    for a in actions.values():
        if a.mark is not None:
            marked[a.mark] = marked.get(a.mark, 0) + 1
    out["marked_safe_in_bag"] = marked
    out["unanswered_states"] = sum(s not in actions for s in steps)
    return out


def _latency(ep: Episode) -> dict[str, Any]:
    states = ep.topics["state"]
    lat = [a.log_ns - states[s].log_ns for s, a in sorted(ep.topics["action"].items()) if s in states]
    return _percentiles_ms(lat)


def _returns(ep: Episode) -> dict[str, Any]:
    rewards = ep.topics["reward"]
    if not rewards:
        return {"return": None, "reward_terms": {}}
    stamps = sorted(rewards)
    names = rewards[stamps[0]].names
    if "reward" not in names:
        raise ReportError(f"reward of episode {ep.tag!r}: no 'reward' channel in {list(names)}")
    values = vectors(ep, "reward", names, "position", stamps)
    sums = values.sum(0)
    return {"return": float(sums[names.index("reward")]),
            "reward_terms": {n: float(v) for n, v in zip(names, sums) if n != "reward"}}


@dataclass
class Recording:
    """A bag as the report reads it: its contract topics, episodes, action_cmd data and env."""

    resolved: dict[str, str | None]
    """Contract topic -> the bag's topic name, or None where the bag has none."""
    episodes: list[Episode]
    cmds: list[np.ndarray]
    """The action_cmd messages' data in log order."""
    steps: list[list[int]]
    """Per episode, the stamps of its steps (its states', else its rewards')."""
    env: str
    env_kwargs: dict[str, Any]

    def first_names(self, topic: str) -> tuple[str, ...] | None:
        return _first_names(self.episodes, topic)


class ReportSection:
    """An env's part of `cogol report` (the class its adapter's `report_section` names): what it adds to each
    episode's row and to the report, and the episode's detail row of the figure (three panels). Built once per
    report; notes it appends go into the report's notes."""

    needs: dict[str, str] = {}
    """Topics beyond the loop's it draws from -> what a bag without them loses (said in the notes)."""

    def __init__(self, rec: Recording, notes: list[str]):
        self.rec, self.notes = rec, notes

    def episode(self, i: int) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """(fields for episode i's row, the series its detail row draws)."""
        return {}, {}

    def fields(self) -> dict[str, Any]:
        """Fields of the whole report."""
        return {}

    def plot(self, axes, series: dict[str, np.ndarray], row: dict[str, Any], tag: str, dt: float) -> None:
        """Draw one episode's detail row on its three axes."""


LOOP_NOTES = (("reward", "returns"), ("action", "latencies and the policy's safe-action marks"),
              ("episode", "the end events' safe-action counts"), ("state", "latencies and states"))
"""What a bag without each loop topic loses."""


def _build(bag: PathLike) -> tuple[dict[str, Any], list[dict[str, np.ndarray]], ReportSection | None]:
    resolved, episodes, cmds, untagged = read_bag(bag)
    env, env_kwargs = detect_env(episodes)
    missing = [t for t in TOPICS if resolved[t] is None and t != "action_cmd"]
    notes: list[str] = []
    if untagged:
        notes.append(f"{sum(untagged.values())} message(s) without an episode tag (header.frame_id empty: not from the "
                     f"stack, e.g. published by hand) left out: "
                     + ", ".join(f"{t} {n}" for t, n in sorted(untagged.items())))
    path = adapter(env, **env_kwargs).report_section
    section_cls = load(path) if path else None
    for t, what in (*LOOP_NOTES, *(section_cls.needs.items() if section_cls else ())):
        if t in missing:
            notes.append(f"the bag has no {t} topic: no {what}")
    steps_of = [sorted(ep.topics["state"]) or sorted(ep.topics["reward"]) for ep in episodes]
    section = section_cls(Recording(resolved, episodes, cmds, steps_of, env, env_kwargs), notes) if section_cls else None
    out_eps, series = [], []
    for i, (ep, steps) in enumerate(zip(episodes, steps_of)):
        row: dict[str, Any] = {"tag": ep.tag, "seed": (ep.begin or {}).get("seed"), "z": (ep.begin or {}).get("z"),
                               "steps": len(steps), "steps_event": (ep.end or {}).get("steps")}
        row.update(_returns(ep))
        row["return_event"] = (ep.end or {}).get("return")
        row.update(_safe_actions(ep, steps))
        row["latency_ms"] = _latency(ep)
        if ep.end is None:
            notes.append(f"episode {ep.tag!r} has no end event in the bag (cut by the recording, or no episode topic)")
        elif row["steps_event"] is not None and row["steps_event"] != len(steps):
            notes.append(f"episode {ep.tag!r}: {len(steps)} steps in the bag but its end event counts "
                         f"{row['steps_event']}: messages were lost in the recording")
        fields, s = section.episode(i) if section else ({}, {})
        row.update(fields)
        out_eps.append(row)
        series.append(s)
    report: dict[str, Any] = {"env": env, "env_kwargs": env_kwargs, "bag": str(bag), "dt": get_spec(env, **env_kwargs).dt,
                              "topics": resolved, "missing": missing, "episodes": out_eps}
    report.update(section.fields() if section else {})
    report["notes"] = notes
    return report, series, section


def build_report(bag: PathLike) -> tuple[dict[str, Any], list[dict[str, np.ndarray]]]:
    """(the report as JSON-ready dict, per episode the series the figure draws)."""
    report, series, _ = _build(bag)
    return report, series


# -- the figure ----------------------------------------------------------------------------------------

def omitted(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", fontsize=8, transform=ax.transAxes, wrap=True)
    ax.set_xticks([])
    ax.set_yticks([])


def plot_report(report: dict[str, Any], series: list[dict[str, np.ndarray]], path: PathLike,
                plot_episodes: int = PLOT_EPISODES, section: ReportSection | None = None) -> list[str]:
    """One figure: a summary row (return, safe actions, latency per episode) and, where the env has a report
    section, its detail row per episode (up to `plot_episodes`; tracking: target/robot angles and belief
    mean/variance; inventory: on-hand, orders and demand per SKU). Returns the tags drawn in detail."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    eps, env = report["episodes"], report["env"]
    detail = list(range(len(eps)))[:max(plot_episodes, 0)] if section is not None else []
    fig, axes = plt.subplots(1 + len(detail), 3, figsize=(14, 3.2 * (1 + len(detail))), squeeze=False)
    x = np.arange(len(eps))
    labels = [e["tag"] or "<untagged>" for e in eps]
    ax = axes[0, 0]
    rets = [e["return"] for e in eps]
    if any(r is not None for r in rets):
        ax.bar(x, [np.nan if r is None else r for r in rets])
        ax.set(title="return per episode (sum of rewards)", xticks=x)
        ax.set_xticklabels(labels, rotation=30, fontsize=6)
    else:
        omitted(ax, "return: the bag has no reward topic")
    ax = axes[0, 1]
    bottom = np.zeros(len(eps))
    sources = sorted({k for e in eps for k in (e["safe_actions_by"] or {})})
    if sources:
        for src in sources:
            v = np.asarray([(e["safe_actions_by"] or {}).get(src, 0) for e in eps], dtype=float)
            ax.bar(x, v, bottom=bottom, label=src)
            bottom += v
        ax.legend(fontsize=7)
    elif any(e["safe_actions"] is not None for e in eps):
        ax.bar(x, [e["safe_actions"] or 0 for e in eps])
    else:
        omitted(ax, "safe actions: no end events in the bag")
    if sources or any(e["safe_actions"] is not None for e in eps):
        for xi, e in zip(x, eps):
            ax.text(xi, (e["safe_actions"] or 0), "n/a" if e["safe_actions"] is None else str(e["safe_actions"]),
                    ha="center", va="bottom", fontsize=7)
        ax.set(title="safe actions per episode (end events)", xticks=x)
        ax.set_xticklabels(labels, rotation=30, fontsize=6)
    ax = axes[0, 2]
    p50 = [e["latency_ms"]["p50"] for e in eps]
    if any(v is not None for v in p50):
        ax.plot(x, [np.nan if v is None else v for v in p50], "o-", label="p50")
        ax.plot(x, [np.nan if e["latency_ms"]["p99"] is None else e["latency_ms"]["p99"] for e in eps], "s--",
                label="p99")
        ax.set(title="latency: action log time - state log time", ylabel="ms", xticks=x)
        ax.set_xticklabels(labels, rotation=30, fontsize=6)
        ax.legend(fontsize=7)
    else:
        omitted(ax, "latency: the bag needs both state and action topics")
    dt = report["dt"]
    for row, i in enumerate(detail, start=1):
        section.plot(axes[row], series[i], eps[i], labels[i], dt)
    fig.suptitle(f"{env} run: {report['bag']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [labels[i] for i in detail]


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else ("inf" if f > 0 else "-inf" if f < 0 else "nan")
    if isinstance(o, np.integer):
        return int(o)
    return o


def write_report(bag: PathLike, out_dir: PathLike, plot_episodes: int = PLOT_EPISODES,
                 series: str | None = None) -> dict[str, Any]:
    """`cogol report`: DIR/report.json and DIR/report.png of the run recorded in `bag`; returns the report. A fleet
    bag (`cogol up --fleet`) gets the fleet report (`report_sections.fleet_report`: the aggregate page, the worst
    series, and `series` "WH/SKU" day by day): {"env": "fleet", "fleet": ...}."""
    out = Path(out_dir)
    try:
        available = bag_topics(bag)
    except Exception as e:  # rosbags' own errors: no such bag, no metadata, not rosbag2
        raise ReportError(f"not a readable rosbag2 bag ({e})") from None
    from cogol_ros.deploy.report_sections import fleet_report, is_fleet_bag, plot_fleet

    if is_fleet_bag(available):
        fleet, draw = fleet_report(bag, series)
        out.mkdir(parents=True, exist_ok=True)
        plot_fleet(fleet, draw, out / "report.png")
        report = {"env": "fleet", "bag": str(bag), "fleet": fleet, "figure": str(out / "report.png"),
                  "notes": fleet["notes"]}
        (out / "report.json").write_text(json.dumps(_jsonable(report), indent=1))
        return report
    if series is not None:
        raise ReportError(f"{bag}: --series is for a fleet bag (cogol up --fleet); this one has no fleet_outcome")
    report, series, section = _build(bag)
    out.mkdir(parents=True, exist_ok=True)
    report["plotted_episodes"] = plot_report(report, series, out / "report.png", plot_episodes, section)
    if len(report["plotted_episodes"]) < len(report["episodes"]) and section is not None:
        report["notes"].append(f"the figure details {len(report['plotted_episodes'])} of {len(report['episodes'])} "
                               "episodes (--plot-episodes)")
    report["figure"] = str(out / "report.png")
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=1))
    return report
