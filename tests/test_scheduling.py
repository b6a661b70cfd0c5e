"""``--cpus`` and ``--batch-scheduling``: every thread of a node, those it started before and after."""

import os
import subprocess
import sys

import pytest

from conftest import ROOT, dqnbot_process, node_alive, stop_process
from robot_bridge.scheduling import parse_cpus

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="CPU affinity is Linux-only")


def test_cpu_lists_are_parsed_and_malformed_ones_refused():
    assert parse_cpus("0") == {0}
    assert parse_cpus("0,2") == {0, 2}
    assert parse_cpus("1-3, 5") == {1, 2, 3, 5}
    for text, reason in (("", "expected CPU numbers"), ("a", "expected CPU numbers"), ("-1", "expected CPU numbers"), ("3-1", "runs backwards")):
        with pytest.raises(ValueError, match=reason):
            parse_cpus(text)


def _threads(pid: int) -> list[tuple[set[int], int]]:
    """The CPUs allowed to each thread of process ``pid``, and its scheduling policy."""
    threads = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            threads.append((os.sched_getaffinity(int(tid)), os.sched_getscheduler(int(tid))))
        except ProcessLookupError:
            pass
    return threads


def test_every_thread_of_the_process_is_pinned_and_batch_scheduled():
    code = """
import os, threading, time
from robot_bridge.scheduling import batch_scheduling, pin_process
started = threading.Event()
before = threading.Thread(target=lambda: (started.set(), time.sleep(5)), daemon=True)
before.start()
started.wait()
pin_process(frozenset({0}))
batch_scheduling()
after = threading.Thread(target=lambda: time.sleep(5), daemon=True)
after.start()
tids = [int(t) for t in os.listdir("/proc/self/task")]
print(len(tids), all(os.sched_getaffinity(t) == {0} for t in tids), all(os.sched_getscheduler(t) == os.SCHED_BATCH for t in tids))
batch_scheduling(False)
print(all(os.sched_getscheduler(t) == os.SCHED_OTHER for t in tids))
"""
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 0, result.stderr
    threads, pinned, batch, restored = result.stdout.split()
    assert int(threads) >= 3 and (pinned, batch, restored) == ("True", "True", "True"), result.stdout


def test_a_sim_node_started_with_cpus_and_batch_scheduling_runs_so(endpoint):
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0", "--cpus", "0", "--batch-scheduling")
    try:
        assert node_alive(endpoint, timeout=30)  # its zenoh session, and the threads it started, are up
        threads = _threads(node.pid)
        assert threads and all(cpus == {0} and policy == os.SCHED_BATCH for cpus, policy in threads), threads
    finally:
        stop_process(node)


def test_a_cpu_this_machine_lacks_is_one_error_line():
    missing = str(os.cpu_count() + 1)
    result = subprocess.run([sys.executable, "-m", "agent.cli", "sim", "--cpus", missing], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert result.returncode == 2
    assert f"--cpus: this machine has no CPU {missing}" in result.stderr and "Traceback" not in result.stderr
