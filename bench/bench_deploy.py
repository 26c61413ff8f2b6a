"""The belief and policy nodes on torch, onnxruntime and numpy alone, in one run: resident memory, start-up time to
the first action, CPU per step.

For each backend the lockstep stack (`cogol_bringup.stack.up`, shipped tracking COGOL checkpoint, or its
`cogol export` for onnx and numpy) runs about `--steps` steps while a monitor (bench_loop's, plus this script's
samples) listens. The numpy run is the stack on a machine without onnxruntime: its processes see an `onnxruntime`
that fails to import (a PYTHONPATH entry), so the nodes' backend auto runs the export on numpy (`NumpyPolicy`);
each node's /proc/<pid>/maps is read while it steps, and the libraries of torch and onnxruntime it has mapped are
reported (`mapped`: none for numpy), so a run on the wrong runtime shows. Per node process:
  rss_mb      resident set size (VmRSS of /proc/<pid>/status), the median of the samples taken while it steps
  ready_s     seconds from the processes' start to the node's output on the ROS graph (belief node: `belief`
              advertised; policy node: `action` advertised): import, checkpoint load, configure, activate
  cpu_ms      CPU time per step while the stack steps (user + system, all threads)
and for the stack: the seconds from the processes' start to the first action heard (the last node to come up
decides it), and the loop period p50. Per backend once more, the launcher as a user starts it: `cogol up` (the CLI,
a process of its own) on the checkpoint or the export for one episode, its VmRSS sampled every 0.1 s while its nodes
run (`launcher_rss_mb`: median and max; issue 33's aim for the export: <= 100 MB). Before the stacks, in this process: the cost of one `update_belief` and one
`act_from` call (one stream, the inputs of a recorded tracking episode) on torch's modules (`Policy.load`), traced
(`Policy.load(traced=True)`, what a torch node runs), onnxruntime (`OnnxPolicy`) and numpy (`NumpyPolicy`), `--calls`
of each, taken in turn call by call, p50 of the wall time per call (on a shared machine the minimum-noise figure).
Backends run in turn, `--repeats` times each (ABCABC...: load drifts on a shared machine); each figure is the median
over the repeats, and every ratio (onnx / torch, numpy / torch, numpy / onnx) is of those medians. Last, the anchor:
the bare `python -c 'import rclpy, numpy; rclpy.init(); n = rclpy.create_node("x")'` process's VmRSS (`anchor_mb`,
median of `--repeats` processes), what any rclpy node with numpy holds before its own code.

    .venv/bin/python bench/bench_deploy.py [--steps 2000] [--repeats 2] [--calls 3000] [--compose] [--checkpoint PATH]

stdout: a table and one JSON line; node output goes to stderr. The load average is printed with the numbers.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
_spec = importlib.util.spec_from_file_location("bench_loop", REPO / "bench" / "bench_loop.py")
bench_loop = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench_loop)

BACKENDS = ("torch", "onnx", "numpy")
RATIOS = (("onnx", "torch"), ("numpy", "torch"), ("numpy", "onnx"))
RUNTIME_LIBS = {"torch": "libtorch", "onnxruntime": "onnxruntime"}
"""Runtime -> a name part of its shared libraries in /proc/<pid>/maps."""
ANCHOR = 'import rclpy, numpy; rclpy.init(); n = rclpy.create_node("x")'
"""The bare rclpy node with numpy: the floor under any node's memory."""
OUTPUT = {"belief": "belief", "policy": "action"}
"""The topic whose advertisement says a node is up (configured, active, its gate passed)."""
GRAPH_NAMES = {"belief": "belief_node", "policy": "policy_node"}


def rss_kb(status: str) -> int:
    """VmRSS in kB from the text of /proc/<pid>/status (0 where the line is missing: a zombie)."""
    for line in status.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def median_or_none(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.median(values)) if values else None


class DeployMonitor(bench_loop.Monitor):
    """bench_loop's monitor (reward stamps, per-process CPU per step), plus: the time of the first action,
    when each node's output appears on the graph, and each node process's RSS while it steps."""

    def __init__(self, domain: int, ns: str, t0: float):
        super().__init__(domain, ns)
        self.t0 = t0
        self.first_action: float | None = None
        self.ready: dict[str, float] = {}
        self.rss: dict[str, list[int]] = {}
        self.mapped: dict[str, list[str]] = {}
        self.node.create_subscription(bench_loop.msg_type("action"), "action", self._on_action,
                                      bench_loop.qos("action"))

    def _on_action(self, msg):
        if self.first_action is None:
            self.first_action = time.monotonic() - self.t0

    def _spin(self):
        next_sample = next_graph = 0.0
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if len(self.ready) < len(OUTPUT) and now >= next_graph:
                self._poll_graph(now)
                next_graph = now + 0.02
            if self.heard and now >= next_sample:
                self._sample_cpu()
                self._sample_rss()
                next_sample = now + 0.1

    def _poll_graph(self, now: float):
        for name, topic in OUTPUT.items():
            if name in self.ready:
                continue
            try:
                pubs = self.node.get_publisher_names_and_types_by_node(GRAPH_NAMES[name], self.ns)
            except Exception:  # noqa: BLE001 - the node is not on the graph yet (rclpy raises NodeNameNonExistentError)
                continue
            if any(t == f"{self.ns}/{topic}" for t, _ in pubs):
                self.ready[name] = now - self.t0

    def _sample_rss(self):
        for name, pid in self._pids.items():
            if name == "bench":
                continue
            try:
                self.rss.setdefault(name, []).append(rss_kb(Path(f"/proc/{pid}/status").read_text()))
                if name not in self.mapped:
                    self.mapped[name] = mapped_runtimes(Path(f"/proc/{pid}/maps").read_text())
            except OSError:
                continue


def mapped_runtimes(maps: str) -> list[str]:
    """The runtimes (`RUNTIME_LIBS`) whose shared libraries a /proc/<pid>/maps text shows mapped."""
    return sorted(rt for rt, lib in RUNTIME_LIBS.items() if lib in maps)


def anchor_rss(repeats: int) -> float | None:
    """Median VmRSS (MB) of `ANCHOR` processes, read by each of itself once its node exists."""
    import subprocess

    code = ANCHOR + "; print(open('/proc/self/status').read())"
    values = []
    for _ in range(repeats):
        out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
        if out.returncode == 0:
            values.append(rss_kb(out.stdout) / 1024)
    return median_or_none(values)


def onnxruntime_blocker(folder: Path) -> str:
    """A PYTHONPATH entry under which `import onnxruntime` fails: the processes of a machine without it."""
    (folder / "onnxruntime").mkdir(parents=True, exist_ok=True)
    (folder / "onnxruntime" / "__init__.py").write_text("raise ImportError('onnxruntime is not installed here "
                                                         "(bench_deploy: the numpy run)')\n")
    return str(folder)


class without_onnxruntime:
    """The environment's PYTHONPATH with `onnxruntime_blocker` first, while the numpy run's processes start."""

    def __init__(self, folder: Path | None):
        self.folder = folder

    def __enter__(self):
        self.saved = os.environ.get("PYTHONPATH")
        if self.folder is not None:
            os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [onnxruntime_blocker(self.folder), self.saved]))

    def __exit__(self, *exc):
        if self.saved is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = self.saved


def call_costs(checkpoint: str, export_dir: str, calls: int, seed: int = 0) -> dict:
    """p50 microseconds per `update_belief` and per `act_from` (one stream) of each runtime, on the situations and
    states of a recorded episode replayed in a loop, the runtimes called in turn (load drifts alike for all)."""
    import torch

    from cogol_ros.envs import make_vec
    from cogol_ros.learn.numpy_policy import NumpyPolicy
    from cogol_ros.learn.onnx_policy import OnnxPolicy
    from cogol_ros.learn.policy import Policy

    torch.set_num_threads(1)
    runtimes = {"torch": Policy.load(checkpoint), "traced": Policy.load(checkpoint, traced=True),
                "onnx": OnnxPolicy.load(export_dir, threads=1), "numpy": NumpyPolicy.load(export_dir)}
    ref = runtimes["torch"]
    env = make_vec(ref.meta["env"], num_envs=1, z=[3.0], autoreset=False, **ref.meta.get("env_kwargs", {}))
    obs, _ = env.reset(seed=seed)
    episode = []
    for _ in range(int(ref.meta["episode_length"])):
        b = ref.update_belief(obs["situation"]) if ref.uses_belief else None
        episode.append((obs["state"][0].copy(), obs["situation"][0].copy(), None if b is None else b[0]))
        obs, *_ = env.step(ref.act_from(obs["state"], obs["situation"], b))
    times = {(name, what): [] for name in runtimes for what in ("update_belief", "act_from")}
    for name, p in runtimes.items():
        p.reset()
    for k in range(calls):
        s, c, b = episode[k % len(episode)]
        for name, p in runtimes.items():
            if p.uses_belief:
                t = time.perf_counter_ns()
                p.update_belief(c)
                times[(name, "update_belief")].append(time.perf_counter_ns() - t)
            t = time.perf_counter_ns()
            p.act_from(s, c, b)
            times[(name, "act_from")].append(time.perf_counter_ns() - t)
    out = {name: {what: float(np.percentile(times[(name, what)], 50)) / 1e3 for what in ("update_belief", "act_from")
                  if times[(name, what)]} for name in runtimes}
    out["ratio_to_torch"] = {name: {w: out[name][w] / out["torch"][w] for w in out[name]}
                             for name in ("traced", "onnx", "numpy")}
    out["ratio_to_onnx"] = {"numpy": {w: out["numpy"][w] / out["onnx"][w] for w in out["numpy"]}}
    return out


def run_backend(backend: str, checkpoint: str, export_dir: str, steps: int, domain: int, ns: str,
                compose: bool, block: Path | None = None) -> dict:
    """One lockstep run of the stack on `backend` (numpy: with onnxruntime blocked under `block`); the raw figures."""
    from cogol_bringup.stack import PATIENT_TIMEOUTS, StackConfig, up
    from cogol_ros.learn import checkpoint as ckpt

    _, meta = ckpt.load(checkpoint, kind="policy")
    episodes, length = bench_loop.episodes_for(steps, int(meta["episode_length"]))
    env_kwargs = dict(meta.get("env_kwargs", {}))
    if length != meta["episode_length"]:
        env_kwargs["episode_length"] = length
    cfg = StackConfig(checkpoint if backend == "torch" else export_dir, env=meta["env"], episodes=episodes,
                      mode="lockstep", namespace=ns, domain_id=domain, env_kwargs=env_kwargs,
                      listeners={"reward": 1, "action": 1}, compose=compose,  # the monitor hears both
                      **PATIENT_TIMEOUTS)  # a late answer waits
    t0 = time.monotonic()
    with DeployMonitor(domain, ns, t0) as mon, bench_loop.stdout_to_stderr(), \
            without_onnxruntime(block if backend == "numpy" else None):
        result = up(cfg, log=lambda s: print(s, file=sys.stderr), timeout=180 + 0.05 * episodes * length)
        end = time.monotonic() + 3.0
        while mon.heard < episodes * length and time.monotonic() < end:
            time.sleep(0.05)
    cpu = mon.cpu_ms_per_step()
    nodes = {}
    for name in ("sim", "belief", "policy", "agent"):
        if name not in cpu and name not in mon.rss:
            continue
        rss = mon.rss.get(name, [])
        nodes[name] = {"rss_mb": float(np.median(rss)) / 1024 if rss else None, "mapped": mon.mapped.get(name),
                       "cpu_ms_per_step": bench_loop.finite_or_none(cpu.get(name, math.nan)),
                       "ready_s": mon.ready.get(name) if name in OUTPUT else None}
    periods = bench_loop.step_periods(mon.stamps)
    return {"backend": backend, "steps": episodes * length, "rewards_heard": mon.heard, "nodes": nodes,
            "first_action_s": mon.first_action, "safe_actions": sum(int(e.get("safe_actions", 0))
                                                                     for e in result["episodes"]),
            "period_p50_ms": float(np.median(periods)) * 1e3 if len(periods) else None}


def launcher_rss(path: str, domain: int, ns: str, block: Path | None = None) -> dict:
    """VmRSS (MB) of a `cogol up PATH` process over one lockstep episode, sampled while its nodes run (with
    onnxruntime blocked under `block`, where given)."""
    import subprocess

    with without_onnxruntime(block):
        env = dict(os.environ)
    proc = subprocess.Popen([sys.executable, "-m", "cogol_ros.cli", "up", path, "--episodes", "1", "--domain-id",
                             str(domain), "--namespace", ns, "--action-timeout", "10", "--input-timeout", "5"],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    samples = []
    status = Path(f"/proc/{proc.pid}/status")
    while proc.poll() is None:
        try:
            children = any(Path(f"/proc/{proc.pid}/task").glob("*/children")) and any(
                (t / "children").read_text().split() for t in Path(f"/proc/{proc.pid}/task").iterdir())
            kb = next(int(x.split()[1]) for x in status.read_text().splitlines() if x.startswith("VmRSS"))
        except (OSError, StopIteration):
            break
        if children:
            samples.append(kb / 1024)
        time.sleep(0.1)
    proc.wait()
    return {"rss_mb": float(np.median(samples)) if samples else None, "max_mb": max(samples) if samples else None,
            "returncode": proc.returncode}


def summarise(runs: list[dict]) -> dict:
    """Medians per backend over the repeats, and the `RATIOS` of them (`ratio_<a>_to_<b>`)."""
    out: dict = {}
    for b in BACKENDS:
        rs = [r for r in runs if r["backend"] == b]
        names = sorted({n for r in rs for n in r["nodes"]}, key=["sim", "belief", "policy", "agent"].index)
        out[b] = {"first_action_s": median_or_none([r["first_action_s"] for r in rs]),
                  "period_p50_ms": median_or_none([r["period_p50_ms"] for r in rs]),
                  "safe_actions": sum(r["safe_actions"] for r in rs),
                  "launcher": next((r["launcher"] for r in rs if "launcher" in r), None),
                  "nodes": {n: {**{k: median_or_none([r["nodes"].get(n, {}).get(k) for r in rs])
                                   for k in ("rss_mb", "cpu_ms_per_step", "ready_s")},
                                "mapped": sorted({m for r in rs for m in (r["nodes"].get(n, {}).get("mapped") or [])})}
                            for n in names}}

    def ratio(a, b):
        return a / b if a is not None and b else None

    for a, b in RATIOS:
        x, y = out[a], out[b]
        out[f"ratio_{a}_to_{b}"] = {
            "first_action_s": ratio(x["first_action_s"], y["first_action_s"]),
            "period_p50_ms": ratio(x["period_p50_ms"], y["period_p50_ms"]),
            "nodes": {n: {k: ratio(x["nodes"].get(n, {}).get(k), v) for k, v in y["nodes"][n].items() if k != "mapped"}
                      for n in y["nodes"]}}
    return out


def table(s: dict, meta: dict, calls: dict | None = None) -> str:
    def f(x, fmt="8.2f"):
        return f"{x:{fmt}}" if x is not None else f"{'-':>8s}"

    lines = []
    if calls:
        lines.append(f"per call, one stream, p50 us ({meta['calls']} calls each):  " + "   ".join(
            f"{name}: " + ", ".join(f"{w} {v:.0f}" for w, v in calls[name].items())
            for name in ("torch", "traced", "onnx", "numpy")))
        lines.append("  ratio to torch's modules: " + "   ".join(
            f"{name}: " + ", ".join(f"{w} {v:.2f}" for w, v in calls["ratio_to_torch"][name].items())
            for name in ("traced", "onnx", "numpy")) + "   numpy / onnx: " + ", ".join(
            f"{w} {v:.2f}" for w, v in calls["ratio_to_onnx"]["numpy"].items()))
    lines += [f"{'':10s} {'':7s} {'RSS MB':>8s} {'ready s':>8s} {'CPU ms':>8s}   (CPU ms per step; medians of "
             f"{meta['repeats']} runs of {meta['steps']} lockstep steps each; runtimes mapped)"]
    for name in s["torch"]["nodes"]:
        for b in BACKENDS:
            v = s[b]["nodes"].get(name, {})
            lines.append(f"{name:10s} {b:7s} {f(v.get('rss_mb'))} {f(v.get('ready_s'))} "
                         f"{f(v.get('cpu_ms_per_step'), '8.3f')}   {','.join(v.get('mapped') or []) or '-'}")
        for a, b in RATIOS:
            rv = s[f"ratio_{a}_to_{b}"]["nodes"].get(name, {})
            lines.append(f"{'':10s} {a[0] + '/' + b[0]:7s} {f(rv.get('rss_mb'))} {f(rv.get('ready_s'))} "
                         f"{f(rv.get('cpu_ms_per_step'), '8.3f')}")
    for b in BACKENDS:
        lines.append(f"stack {b:7s} first action {f(s[b]['first_action_s'])} s after start, loop period p50 "
                     f"{f(s[b]['period_p50_ms'], '.3f')} ms, {s[b]['safe_actions']} safe actions")
    for a, b in RATIOS:
        r = s[f"ratio_{a}_to_{b}"]
        lines.append(f"{a} / {b}: first action {f(r['first_action_s'], '.2f')}, loop period "
                     f"{f(r['period_p50_ms'], '.2f')}")
    for b in BACKENDS:
        la = s[b].get("launcher") or {}
        lines.append(f"launcher `cogol up` on {b:5s}: RSS {f(la.get('rss_mb'), '.1f')} MB median, {f(la.get('max_mb'), '.1f')} "
                     f"MB max while its nodes run (exit {la.get('returncode')})")
    lines.append(f"anchor `python -c '{ANCHOR}'`: RSS {f(meta.get('anchor_mb'), '.1f')} MB")
    lines.append(f"load average {meta['load_avg_1min_before']:.2f} -> {meta['load_avg_1min_after']:.2f} on "
                 f"{meta['cpus']} CPUs")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="lockstep steps per run (about)")
    ap.add_argument("--repeats", type=int, default=2, help="runs per backend, interleaved")
    ap.add_argument("--checkpoint", default=str(bench_loop.ASSET), help="policy checkpoint (exported for onnx)")
    ap.add_argument("--compose", action="store_true", help="belief and policy nodes in one process")
    ap.add_argument("--calls", type=int, default=3000, help="in-process calls per runtime (0: skip)")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID, 0-101 (default: random)")
    a = ap.parse_args()
    if a.steps < 2 or a.repeats < 1:
        ap.error("--steps must be >= 2 and --repeats >= 1")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(
        os.pathsep))])  # the nodes run this working tree's code
    from node_runtime.process import fast_discovery

    fast_discovery()  # the monitor's participant too: the stack's Fast DDS profile, as cogol up's
    domain = a.domain if a.domain is not None else random.SystemRandom().randint(1, 101)
    from cogol_ros.deploy.onnx_export import export

    load0 = os.getloadavg()[0]
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench-deploy-") as tmp:
        block = Path(tmp) / "no-onnxruntime"
        export_dir = str(export(a.checkpoint, Path(tmp) / "export").paths["actor"].parent)
        calls = call_costs(a.checkpoint, export_dir, a.calls) if a.calls > 0 else None
        for i in range(a.repeats):
            for b in BACKENDS:
                runs.append(run_backend(b, a.checkpoint, export_dir, a.steps, domain,
                                        f"/bench_deploy_{os.getpid()}_{b}_{i}", a.compose, block))
        for b in BACKENDS:
            launched = launcher_rss(a.checkpoint if b == "torch" else export_dir, domain,
                                    f"/bench_deploy_{os.getpid()}_{b}_launcher", block if b == "numpy" else None)
            next(r for r in runs if r["backend"] == b)["launcher"] = launched
    meta = {"steps": runs[0]["steps"], "repeats": a.repeats, "compose": a.compose, "checkpoint": a.checkpoint,
            "calls": a.calls, "anchor_mb": anchor_rss(max(3, a.repeats)),
            "cpus": os.cpu_count(), "load_avg_1min_before": round(load0, 2),
            "load_avg_1min_after": round(os.getloadavg()[0], 2)}
    s = summarise(runs)
    print(table(s, meta, calls))
    print(json.dumps({**meta, **s, "calls_us": calls, "runs": runs}, allow_nan=False))


if __name__ == "__main__":
    main()
