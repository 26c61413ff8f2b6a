"""Where each node's CPU goes per step of the lockstep loop: the stack of bench_loop.py with every node under
cProfile, grouped into what the step is made of.

Each node process runs under this script (`--wrap`): cProfile with the thread's CPU clock (time.thread_time_ns,
so waiting costs nothing and other threads' work is not charged), switched on by SIGUSR2 once the stack has
stepped `--skip` steps and off `--skip` steps before the end, so imports, loading and the last flush are left out.
What cProfile sees is the node's Python thread: the middleware's own threads (DDS receive, acknowledgements)
are not in it; the table gives their share as the process's CPU per step minus the profiled thread's (the
process total comes from /proc, over the same window). Profiling slows Python code (the CPU per step is
about twice bench_loop's): read the shares, not the milliseconds.

    .venv/bin/python bench/profile_loop.py [--steps 3000] [--skip 200] [--compose] [--backend torch|onnx|numpy]
                                           [--top 8] [--out DIR]

stdout: per node, the CPU ms per profiled step in each group and its share, then the top functions by own
time; one JSON line. `--out DIR` keeps each node's .prof file (pstats) for a closer look.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import random
import re
import signal
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

GROUPS = (
    ("publish (rclpy -> DDS write)", r"rclpy/publisher\.py|method 'publish'|_rclpy_pybind11\.publish"),
    ("messages built (sent and received)", r"/(sensor_msgs|std_msgs|builtin_interfaces|diagnostic_msgs)/msg/"),
    ("executor (wait, take, callbacks' C side)", r"_rclpy_pybind11\.spin_once|rclpy/(executors|context|timer|"
                                                  r"task|clock|time)\.py"),
    ("network call (torch, onnxruntime, numpy graph)", r"torch/|onnxruntime|_call_impl|method 'run' of|"
                                                        r"built-in method torch|cogol_ros/learn/numpy_graph\.py"),
    ("policy inputs (checks, layout)", r"cogol_ros/learn/(inputs|agent_input|policy|onnx_policy|numpy_policy|"
                                       r"belief)\.py"),
    ("contract conversion and checks", r"cogol_ros/deploy/contract\.py|node_runtime/messages\.py"),
    ("environment step (sim)", r"cogol_ros/envs/|mujoco"),
    ("pairing, loop, gate", r"policy_node/pairing\.py|sim_node/loop\.py"),
    ("diagnostics and logging", r"node_runtime/diagnostics\.py|rclpy/impl/rcutils_logger|logging"),
    ("node callbacks (the rest of them)", r"policy_node/|sim_node/|node_runtime/"),
    ("numpy", r"numpy/|method '(reduce|astype|copy|tobytes)' of|built-in method numpy"),
)
"""(name, regex on 'file:line(function)') in order: a function's own time goes to the first group it matches."""


# -- inside a node process ----------------------------------------------------------------------------
def wrap(out: str, module: str, args: list[str]) -> None:
    """Run `module` as __main__ with a cProfile on the thread's CPU clock that SIGUSR2 switches on and off."""
    import cProfile
    import runpy

    prof = cProfile.Profile(timer=time.thread_time_ns, timeunit=1e-9)
    state = {"on": False, "windows": 0}

    def toggle(signum, frame):
        if state["on"]:
            prof.disable()
        else:
            prof.enable()
            state["windows"] += 1
        state["on"] = not state["on"]

    signal.signal(signal.SIGUSR2, toggle)
    sys.argv = [module, *args]
    try:
        runpy.run_module(module, run_name="__main__", alter_sys=True)
    except SystemExit:
        pass
    finally:
        if state["on"]:
            prof.disable()
        prof.dump_stats(out)


# -- the run -----------------------------------------------------------------------------------------------
def load_bench_loop():
    spec = importlib.util.spec_from_file_location("bench_loop", REPO / "bench" / "bench_loop.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def group_of(key: str) -> str:
    for name, pattern in GROUPS:
        if re.search(pattern, key):
            return name
    return "other"


def summarise_profile(path: str, steps: int, top: int) -> dict:
    """Own CPU time per group and the top functions, in ms per profiled step."""
    import pstats

    stats = pstats.Stats(path).stats  # {(file, line, func): (cc, nc, tt, ct, callers)}
    groups: dict[str, float] = {}
    funcs = []
    for (file, line, func), (_, _, tt, _, _) in stats.items():
        key = f"{file}:{line}({func})"
        groups[group_of(key)] = groups.get(group_of(key), 0.0) + tt
        funcs.append((tt, key))
    total = sum(groups.values())
    return {"profiled_ms_per_step": total * 1e3 / steps,
            "groups": {k: {"ms_per_step": v * 1e3 / steps, "share": v / total if total else 0.0}
                       for k, v in sorted(groups.items(), key=lambda kv: -kv[1])},
            "top": [{"ms_per_step": tt * 1e3 / steps, "function": key.replace(str(REPO) + "/", "")}
                    for tt, key in sorted(funcs, reverse=True)[:top]]}


def run(a, bench_loop, prof_dir: Path) -> dict:
    from cogol_bringup import stack
    from cogol_bringup.stack import StackConfig, up
    from cogol_ros.learn.backends import read_meta

    def executable(pkg: str, exe: str) -> list[str]:  # each node under this script's --wrap
        return [sys.executable, str(Path(__file__).resolve()), "--wrap", str(prof_dir / f"{exe}.prof"),
                f"{pkg}.{exe}", "--"]

    stack.executable = executable
    checkpoint = a.checkpoint
    if a.backend in ("onnx", "numpy"):
        from cogol_ros.deploy.onnx_export import export

        checkpoint = str(export(checkpoint, prof_dir / "export").paths["actor"].parent)
    meta = read_meta(checkpoint)
    episodes, length = bench_loop.episodes_for(a.steps, int(meta["episode_length"]))
    total = episodes * length
    if total <= 2 * a.skip + 100:
        raise SystemExit(f"--steps {a.steps} leaves fewer than 100 profiled steps after --skip {a.skip} at each end")
    domain = random.SystemRandom().randint(1, 101)
    ns = f"/profile_loop_{os.getpid()}"
    cfg = StackConfig(checkpoint, env=meta["env"], episodes=episodes, mode="lockstep", namespace=ns, domain_id=domain,
                      env_kwargs=dict(meta.get("env_kwargs", {})), listeners={"reward": 1}, compose=a.compose,
                      backend=a.backend, **stack.PATIENT_TIMEOUTS)

    class Toggler(bench_loop.Monitor):
        """bench_loop's monitor; at the window's first and last reward it signals every node (SIGUSR2) and
        samples their process CPU."""

        window = {}

        def _on_reward(self, msg):
            super()._on_reward(msg)
            if self.heard in (a.skip, total - a.skip):
                pids = self._children()
                for pid in pids.values():
                    os.kill(pid, signal.SIGUSR2)
                cpu = {n: bench_loop.proc_cpu_s(Path(f"/proc/{pid}/stat").read_text()) for n, pid in pids.items()}
                self.window[self.heard] = cpu

    with Toggler(domain, ns) as mon, bench_loop.stdout_to_stderr():
        up(cfg, log=lambda s: print(s, file=sys.stderr), timeout=300 + 0.1 * total)
    steps = total - 2 * a.skip
    first, last = mon.window.get(a.skip, {}), mon.window.get(total - a.skip, {})
    out = {"backend": a.backend, "compose": a.compose, "profiled_steps": steps, "nodes": {},
           "load_avg_1min": round(os.getloadavg()[0], 2), "cpus": os.cpu_count()}
    for prof in sorted(prof_dir.glob("*.prof")):
        name = {"sim_node": "sim", "belief_node": "belief", "policy_node": "policy", "agent": "agent"}.get(prof.stem)
        node = summarise_profile(str(prof), steps, a.top)
        if name in first and name in last:
            node["process_ms_per_step"] = (last[name] - first[name]) * 1e3 / steps
            node["other_threads_ms_per_step"] = node["process_ms_per_step"] - node["profiled_ms_per_step"]
        out["nodes"][prof.stem] = node
    return out


def table(r: dict) -> str:
    lines = [f"profiled {r['profiled_steps']} lockstep steps, backend {r['backend']}"
             + (", belief and policy in one process" if r["compose"] else "")
             + f", load {r['load_avg_1min']} on {r['cpus']} CPUs (ms per step under cProfile: read the shares)"]
    for name, n in r["nodes"].items():
        extra = ""
        if "process_ms_per_step" in n:
            extra = (f"; the process {n['process_ms_per_step']:.3f} ms, its other threads (DDS) "
                     f"{n['other_threads_ms_per_step']:.3f} ms")
        lines.append(f"{name}: Python thread {n['profiled_ms_per_step']:.3f} ms per step{extra}")
        for g, v in n["groups"].items():
            if v["share"] >= 0.01:
                lines.append(f"    {v['share'] * 100:5.1f}%  {v['ms_per_step']:.3f} ms  {g}")
        lines.append("  top functions (own time):")
        lines += [f"    {t['ms_per_step']:.3f} ms  {t['function']}" for t in n["top"]]
    return "\n".join(lines)


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--wrap":  # inside a node process
        out, module, *rest = sys.argv[2:]
        return wrap(out, module, rest[1:] if rest[:1] == ["--"] else rest)
    bench_loop = load_bench_loop()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3000, help="lockstep steps (about)")
    ap.add_argument("--skip", type=int, default=200, help="steps left out at the start and at the end")
    ap.add_argument("--compose", action="store_true", help="belief and policy nodes in one process")
    ap.add_argument("--backend", choices=("torch", "onnx", "numpy"), default="torch",
                    help="the belief and policy nodes' runtime (onnx, numpy: the checkpoint exported first)")
    ap.add_argument("--checkpoint", default=str(bench_loop.ASSET))
    ap.add_argument("--top", type=int, default=8, help="functions listed per node")
    ap.add_argument("--out", default=None, help="keep the .prof files here")
    a = ap.parse_args()
    os.environ["PYTHONPATH"] = os.pathsep.join([str(REPO), *filter(None, os.environ.get("PYTHONPATH", "").split(
        os.pathsep))])
    with tempfile.TemporaryDirectory(prefix="profile-loop-") as tmp:
        prof_dir = Path(a.out) if a.out else Path(tmp)
        prof_dir.mkdir(parents=True, exist_ok=True)
        r = run(a, bench_loop, prof_dir)
    print(table(r))
    print(json.dumps(r))


if __name__ == "__main__":
    main()
