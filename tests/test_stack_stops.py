"""`cogol up` and its nodes as a supervisor (systemd, `docker stop`, a shell) sees them: a stop signal to the
launcher stops every node (the bag closed) and the exit code says it was stopped (128 + the signal, 130 for a
Ctrl-C, no traceback); a launcher killed with -9 leaves no node running (the nodes' parent-death signal, and
their check of the parent pid where that signal is missing); a sim that cannot start is the stack's exit code.
"""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.timeout(300)


def domain() -> int:
    return 102 + os.getpid() % 100  # away from the random 1..101 of the other modules


def alive(pid: int) -> bool:
    """Whether process `pid` still runs (a zombie, exited but not reaped, does not)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except (FileNotFoundError, ProcessLookupError):
        return False


def children(pid: int) -> set[int]:
    out = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        out |= {int(c) for c in (task / "children").read_text().split()}
    return out


def wait_until(cond, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def start_up(checkpoint: str, tmp_path: Path, *extra: str) -> subprocess.Popen:
    """`cogol up` of many lockstep episodes with a recorder, in its own session (a terminal's job)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain()), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "cogol_ros.cli", "up", checkpoint, "--episodes", "1000",
                             "--record", str(tmp_path / "bag"), "--namespace", f"/stops_{os.getpid()}", *extra],
                            cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def first_episode(proc: subprocess.Popen) -> str:
    """Read the launcher's stdout up to its first episode line (the whole stack runs by then)."""
    line = proc.stdout.readline()
    while line and not line.startswith("episode "):
        line = proc.stdout.readline()
    assert line, f"the stack never finished an episode: {proc.stderr.read()[-3000:]}"
    return line


@pytest.mark.parametrize("sig, to_group", [("SIGINT", True), ("SIGTERM", False), ("SIGHUP", False)],
                         ids=["ctrl-c", "sigterm", "sighup"])
def test_a_stop_signal_stops_every_node_and_the_exit_code_says_so(situational, tmp_path, sig, to_group):
    """Ctrl-C reaches the whole foreground group (launcher and nodes); a supervisor's SIGTERM or a hang-up only the
    launcher, which forwards it. Either way: every node exits, the bag is closed and readable, the launcher exits
    with 128 + the signal and one line saying so, without a traceback."""
    proc = start_up(situational, tmp_path)
    try:
        first_episode(proc)
        nodes = children(proc.pid)
        assert len(nodes) == 3, nodes  # recorder, policy node, sim
        signum = getattr(signal, sig)
        os.killpg(proc.pid, signum) if to_group else proc.send_signal(signum)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 128 + signum, (proc.returncode, err[-3000:])
    assert f"cogol up: stopped by {sig}" in err and "Traceback" not in err + out, err[-3000:]
    assert not [p for p in nodes if alive(p)]
    with Reader(tmp_path / "bag") as r:  # closed cleanly by the recorder on the forwarded signal
        assert {t.rsplit("/", 1)[-1]: i.msgcount for t, i in r.topics.items()}["episode"] >= 2


def test_nodes_stop_when_the_launcher_is_killed(situational, tmp_path):
    """kill -9 of `cogol up` (no forwarding possible): its nodes get the parent-death signal and stop cleanly,
    the recorder closing its bag."""
    proc = start_up(situational, tmp_path)
    try:
        first_episode(proc)
        nodes = children(proc.pid)
        assert len(nodes) == 3, nodes
        proc.kill()
        proc.wait(timeout=10)
        wait_until(lambda: not [p for p in nodes if alive(p)], 30, "the orphaned nodes to stop")
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
    with Reader(tmp_path / "bag") as r:
        assert r.message_count > 0


PARENT = """
import os, subprocess, sys, time
env = dict(os.environ, COGOL_STOP_WITH_PARENT=str(os.getpid()))
child = subprocess.Popen([sys.executable, "-c", sys.argv[1]], env=env, stderr=open(sys.argv[2], "w"))
print(child.pid, flush=True)
time.sleep(600)
"""

NODE = """
from node_runtime import process
{patch}
process.install_stop_signals()
from sim_node.sim_node import main
main(["--ros-args", "-r", "__ns:=/orphan_{tag}"])  # no policy: it waits for one for ever
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("path", ["death-signal", "parent-poll"])
def test_a_node_whose_launcher_died_stops(tmp_path, path):
    """Each of the two ways a node notices its launcher is gone, alone: the kernel's parent-death signal (the
    parent-pid check disabled), and the spin loop's parent-pid check (the death signal unavailable, as where there
    is no prctl). The node stops within seconds, with exit code 0 (its process is gone)."""
    patch = ("process.parent_gone = lambda: False" if path == "death-signal" else
             "process._set_parent_death_signal = lambda signum: False")
    log = tmp_path / "node.log"
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain()))
    parent = subprocess.Popen([sys.executable, "-c", PARENT, textwrap.dedent(NODE.format(patch=patch, tag=path.replace("-", "_"))),
                               str(log)], cwd=REPO, env=env, stdout=subprocess.PIPE, text=True)
    try:
        node = int(parent.stdout.readline())
        wait_until(lambda: "first step" in log.read_text() or not alive(node), 60, "the node to spin")
        assert alive(node), log.read_text()
        parent.kill()
        parent.wait()
        t0 = time.monotonic()
        wait_until(lambda: not alive(node), 20, f"the node to notice its parent is gone ({path})")
        print(f"{path}: stopped {time.monotonic() - t0:.2f} s after its parent was killed")
    finally:
        if parent.poll() is None:
            parent.kill()
    text = log.read_text()
    assert "Traceback" not in text and "did not finish within" not in text, text
    if path == "parent-poll":
        assert "the process that started this node (pid" in text and "is gone: stopping" in text, text


@pytest.mark.timeout(120)
def test_a_sim_that_cannot_start_ends_the_stack_with_its_code(situational, capfd):
    """env_kwargs the env does not take: the sim logs one FATAL line (no TypeError traceback) and exits 2; the stack
    stops with the sim's code (StackError.code, what `cogol up` exits with) and one message naming it."""
    from cogol_bringup.stack import StackConfig, StackError, up

    cfg = StackConfig(situational, env_kwargs={"bogus": 1}, domain_id=domain(), namespace=f"/stops_bad_{os.getpid()}")
    with pytest.raises(StackError) as e:
        up(cfg, log=print, timeout=90)
    err = capfd.readouterr().err
    assert e.value.code == 2 and "sim_node exited with code 2 (it could not start" in str(e.value), str(e.value)
    assert "cannot start: tracking: unknown env kwarg(s) bogus; valid: " in err and "Traceback" not in err, err
    assert e.value.result["exit_codes"]["sim_node"] == 2


@pytest.mark.timeout(120)
def test_cogol_up_after_a_start_failure_prints_no_mean_of_no_episodes():
    """`cogol up` whose sim cannot start (env_kwargs its env refuses): exit 2 with the sim's one message, and no
    "0 episodes, mean return 0.00" summary (there is no episode to average)."""
    ck = REPO / "cogol_ros" / "assets" / "tracking_situational.safetensors"
    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", str(ck), "--env-arg", "bogus=1", "--episodes",
                           "1", "--domain-id", str(domain()), "--namespace", f"/stops_nomean_{os.getpid()}"],
                          cwd=REPO, capture_output=True, text=True, timeout=100)
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert "cogol up: sim_node exited with code 2 (it could not start" in proc.stderr, proc.stderr[-3000:]
    assert "episodes, mean return" not in proc.stdout and "mean return 0.00" not in proc.stdout + proc.stderr


def catches(pid: int, signum: int) -> bool:
    """Whether process `pid` has a handler for `signum` (the SigCgt mask of /proc/<pid>/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_a_stop_signal_while_a_node_starts_is_a_quiet_exit(checkpoint, sig):
    """A belief node stopped while it imports and loads (torch takes seconds): once its stop handlers are in (the
    first thing its module does), the signal is taken when the build is done (never raised inside it: an exception
    inside torch's C++ import code aborts the process, soak run 47) and the node exits with code 0 by itself,
    before its watchdog or a launcher's kill: no KeyboardInterrupt traceback, no abort, no forced stop."""
    from cogol_bringup.stack import executable

    env = dict(os.environ, ROS_DOMAIN_ID=str(domain()))
    p = subprocess.Popen(executable("policy_node", "belief_node") + ["--ros-args", "-p", f"agent:={checkpoint}",
                                                                      "-r", f"__ns:=/start_stop_{os.getpid()}"],
                         env=env, cwd=REPO, stderr=subprocess.PIPE, text=True)
    try:
        wait_until(lambda: catches(p.pid, signal.SIGHUP) or p.poll() is not None, 60, "the stop handlers")
        p.send_signal(getattr(signal, sig))
        t0 = time.monotonic()
        _, err = p.communicate(timeout=60)
        took = time.monotonic() - t0
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0 and "Traceback" not in err and "terminate called" not in err, err[-3000:]
    assert "did not finish within" not in err and "activate: now active" not in err, err[-3000:]  # never active
    print(f"{sig} during the start: exit 0 after {took:.1f} s")


@pytest.fixture
def tiny_disk(tmp_path):
    """A 200 kB tmpfs (root only; test_bag.py injects the same write error without one), unmounted afterwards."""
    mnt = tmp_path / "tiny"
    mnt.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(mnt)],
                                           capture_output=True).returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


@pytest.mark.timeout(420)  # three episodes of a whole stack: minutes on a loaded machine
def test_a_full_disk_under_the_recorder_is_reported_by_cogol_up(situational, tiny_disk):
    """`cogol up --record` onto a disk that fills up in the second episode: the control loop runs all its episodes,
    `cogol up` names the recorder's failure once as it happens and again at the end with the messages kept and
    dropped, exits 1, without a traceback; the bag reads back with what was kept."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain()), PYTHONUNBUFFERED="1")
    bag = tiny_disk / "bag"
    proc = subprocess.run([sys.executable, "-m", "cogol_ros.cli", "up", situational, "--episodes", "3", "--record",
                           str(bag), "--namespace", f"/stops_full_{os.getpid()}", "--action-timeout", "10",
                           "--input-timeout", "5"], cwd=REPO, env=env, capture_output=True, text=True, timeout=280)
    out, err = proc.stdout, proc.stderr
    assert proc.returncode == 1, (proc.returncode, err[-3000:])
    assert "Traceback" not in out + err, err[-3000:]
    assert out.count("episode ep") == 3 and "0 safe actions" in out, out  # the loop itself went on
    assert "bag write failed (No space left on device)" in out and "the run goes on" in out, out  # as it happened
    final = [line for line in err.splitlines() if line.startswith("cogol up: recorder exited with code 1")]
    assert len(final) == 1, err[-3000:]
    m = __import__("re").search(r"(\d+) messages kept, (\d+) dropped \(bag (\S+), readable\)", final[0])
    assert m and Path(m.group(3)) == bag, final[0]
    kept, dropped = int(m.group(1)), int(m.group(2))
    with Reader(bag) as r:
        assert r.message_count == kept and kept > 400 and dropped > 0


@pytest.mark.timeout(60)
def test_a_second_stop_signal_while_a_node_starts_ends_it_at_once():
    """While a node is still built, a stop waits for the build; the same signal delivered twice at once (Ctrl-C
    reaches the whole group and `cogol up` forwards it) is one request, a signal repeated later ends the process
    at once with 128 + the signal."""
    code = ("import os, signal, time\nfrom node_runtime import process\nprocess.install_stop_signals()\n"
            "os.kill(os.getpid(), signal.SIGINT); os.kill(os.getpid(), signal.SIGINT)\n"
            "time.sleep(0.3)\nprint('still building', process.stop_requested(), flush=True)\n"
            "time.sleep(1.2)\nos.kill(os.getpid(), signal.SIGINT)\ntime.sleep(30)  # a build that takes long\n")
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=40)
    assert proc.stdout == "still building True\n" and proc.returncode == 130, (proc.stdout, proc.stderr)
    assert time.monotonic() - t0 < 20 and "Traceback" not in proc.stderr


def _loading_rclpy(pid: int) -> bool:
    try:
        return "librcl.so" in Path(f"/proc/{pid}/maps").read_text()
    except OSError:
        return False


@pytest.mark.timeout(120)
@pytest.mark.parametrize("when", ["while rclpy loads", "3 s in"])
def test_ctrl_c_while_cogol_up_still_loads_is_quiet_and_exits_130(when):
    """Ctrl-C while `cogol up` still loads (the signal is sent once rclpy's core library is mapped: `up` imports it
    before it installs its stop handlers, and an interrupted pybind11 import re-raises as an ImportError) or while
    it starts the stack: one line and the shell's 130, no KeyboardInterrupt traceback. (Its parser no longer reads
    the training configs, so torch, which this test used to catch loading, is never imported by the launcher.)"""
    ck = REPO / "cogol_ros" / "assets" / "tracking_cogol.safetensors"
    proc = subprocess.Popen([sys.executable, "-m", "cogol_ros.cli", "up", str(ck), "--episodes", "1", "--domain-id",
                             str(domain()), "--namespace", f"/ctrlc_{os.getpid()}"], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    if when == "3 s in":
        time.sleep(3.0)
    else:
        wait_until(lambda: _loading_rclpy(proc.pid) or proc.poll() is not None, 60, "rclpy's import in cogol up")
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=90)
    assert proc.returncode == 130, (proc.returncode, out[-2000:], err[-3000:])
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err[-3000:]


@pytest.mark.timeout(120)
def test_a_stop_signal_repeated_while_nodes_stop_leaves_the_stop_clean():
    """SIGINT or SIGTERM to spinning nodes, and the same signal again 50, 100 or 150 ms later (Ctrl-C pressed twice,
    a supervisor's retry): the repeat lands while the node is destroyed or the interpreter exits, and must not turn
    the clean stop into a death by the signal (Python's exit puts the default action back; the node ignores stop
    signals once it is shut down). Every node exits 0, without a traceback or a forced stop."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain()))
    cases = [(sig, delay) for sig in (signal.SIGINT, signal.SIGTERM) for delay in (0.05, 0.10, 0.15)]
    procs = [subprocess.Popen([sys.executable, "-m", "sim_node.sim_node", "--ros-args", "-r",
                               f"__ns:=/twice_{os.getpid()}_{k}"],
                              env=env, cwd=REPO, stderr=subprocess.PIPE, text=True) for k in range(len(cases))]
    try:
        for p in procs:  # spinning: its start wait (no policy comes) is logged after a second
            line = p.stderr.readline()
            while line and "first step: waiting for" not in line:
                line = p.stderr.readline()
            assert line, f"a sim did not start (exit {p.wait()})"
        t0 = time.monotonic()
        for p, (sig, _) in zip(procs, cases):
            p.send_signal(sig)
        for (p, (sig, delay)) in sorted(zip(procs, cases), key=lambda pc: pc[1][1]):
            time.sleep(max(0.0, t0 + delay - time.monotonic()))
            if p.poll() is None:
                p.send_signal(sig)
        results = [(sig.name, delay, p.wait(timeout=30), p.stderr.read()) for p, (sig, delay) in zip(procs, cases)]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    bad = [(s, d, code, err[-500:]) for s, d, code, err in results
           if code != 0 or "Traceback" in err or "did not finish within" in err]
    assert not bad, bad


def test_ctrl_c_twice_during_the_stop_is_still_a_clean_stop_of_cogol_up(situational, tmp_path):
    """Ctrl-C, then Ctrl-C again 100 ms later, to the whole group (launcher and nodes) of a running `cogol up`: the
    repeat is ignored as `ros2 launch` ignores it (said once), no node is killed, every node exits 0, and the
    launcher's exit code is the one of a single Ctrl-C (130), the bag closed."""
    proc = start_up(situational, tmp_path)
    try:
        first_episode(proc)
        nodes = children(proc.pid)
        assert len(nodes) == 3, nodes
        os.killpg(proc.pid, signal.SIGINT)
        time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, (proc.returncode, err[-3000:])
    assert "killing it" not in err + out and "Traceback" not in err + out, err[-3000:]
    final = [line for line in err.splitlines() if line.startswith("cogol up: stopped by SIGINT")]
    assert final == ["cogol up: stopped by SIGINT: the nodes were stopped (recorder 0, policy_node 0, sim_node 0)"], \
        err[-3000:]
    assert not [p for p in nodes if alive(p)]
    with Reader(tmp_path / "bag") as r:
        assert r.message_count > 0
