"""``--cpus``: a node pinned to CPUs, all of its threads, those it started before and after."""

import os
import subprocess
import sys

import pytest

from conftest import ROOT, dqnbot_process, node_alive, stop_process
from robot_bridge.cpus import parse_cpus

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux-only")


def test_cpu_lists_are_parsed_and_malformed_ones_refused():
    assert parse_cpus("0") == {0}
    assert parse_cpus("0,2") == {0, 2}
    assert parse_cpus("1-3, 5") == {1, 2, 3, 5}
    for text, reason in (("", "expected CPU numbers"), ("a", "expected CPU numbers"), ("-1", "expected CPU numbers"), ("3-1", "runs backwards")):
        with pytest.raises(ValueError, match=reason):
            parse_cpus(text)


def _affinities(pid: int) -> list[set[int]]:
    """The CPUs allowed to each thread of process ``pid``."""
    masks = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            masks.append(os.sched_getaffinity(int(tid)))
        except ProcessLookupError:
            pass
    return masks


def test_every_thread_of_the_process_is_pinned():
    code = """
import os, threading, time
from robot_bridge.cpus import pin_process
started = threading.Event()
before = threading.Thread(target=lambda: (started.set(), time.sleep(5)), daemon=True)
before.start()
started.wait()
pin_process(frozenset({0}))
after = threading.Thread(target=lambda: time.sleep(5), daemon=True)
after.start()
print(sorted({frozenset(os.sched_getaffinity(int(t))) == {0} for t in os.listdir("/proc/self/task")}), len(os.listdir("/proc/self/task")))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 0, result.stderr
    pinned, threads = result.stdout.split(" ", 1)
    assert pinned == "[True]" and int(threads) >= 3, result.stdout


def test_a_sim_node_started_with_cpus_runs_there_only(endpoint):
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0", "--cpus", "0")
    try:
        assert node_alive(endpoint, timeout=30)  # its zenoh session, and the threads it started, are up
        masks = _affinities(node.pid)
        assert masks and all(mask == {0} for mask in masks), masks
    finally:
        stop_process(node)


def test_a_cpu_this_machine_lacks_is_one_error_line():
    missing = str(os.cpu_count() + 1)
    result = subprocess.run([sys.executable, "-m", "agent.cli", "sim", "--cpus", missing], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 2
    assert f"--cpus: this machine has no CPU {missing}" in result.stderr and "Traceback" not in result.stderr
