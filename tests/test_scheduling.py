"""``--cpus`` and ``--batch-scheduling``: every thread of a node, those it started before and after;
``--keep-cpus-awake``: the kernel's CPU latency limit held at 0 while the process runs."""

import os
import subprocess
import sys

import pytest

from conftest import ROOT, dqnbot_process, node_alive, stop_process
from robot_bridge.errors import UserError
from robot_bridge.scheduling import CPU_LATENCY_DEVICE, cpu_latency_limit, keep_cpus_awake, parse_cpus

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


def _latency_limit_settable() -> bool:
    """Whether this test may request a CPU latency limit, and can tell when its own request holds."""
    return os.access(CPU_LATENCY_DEVICE, os.W_OK) and cpu_latency_limit() != 0


needs_pm_qos = pytest.mark.skipif(not _latency_limit_settable(), reason=f"needs write access to {CPU_LATENCY_DEVICE}, with no other process holding it at 0")


@needs_pm_qos
def test_cpus_are_kept_awake_exactly_while_the_request_is_open():
    before = cpu_latency_limit()
    with keep_cpus_awake():
        assert cpu_latency_limit() == 0
    assert cpu_latency_limit() == before


@needs_pm_qos
def test_a_node_started_with_keep_cpus_awake_holds_them_awake_until_it_exits(endpoint):
    before = cpu_latency_limit()
    node = dqnbot_process("sim", "--listen", endpoint, "--status-every", "0", "--keep-cpus-awake")
    try:
        assert node_alive(endpoint, timeout=30)
        assert cpu_latency_limit() == 0
    finally:
        stop_process(node)
    assert cpu_latency_limit() == before


def test_keeping_cpus_awake_where_the_kernel_offers_no_way_is_a_clear_error(tmp_path):
    with pytest.raises(UserError, match=r"--keep-cpus-awake: cannot open .*cpu_dma_latency: No such file or directory"):
        keep_cpus_awake(str(tmp_path / "cpu_dma_latency"))
    assert not (tmp_path / "cpu_dma_latency").exists()  # never created in its place
    if os.access("/dev/full", os.W_OK):  # a device that takes no write
        with pytest.raises(UserError, match="--keep-cpus-awake: /dev/full refused the request: No space left on device"):
            keep_cpus_awake("/dev/full")
