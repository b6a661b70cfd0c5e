"""Where and how the kernel runs a node's threads: ``--cpus``, ``--batch-scheduling`` and
``--keep-cpus-awake``.

A lockstep loop is a chain of hand-overs between threads: the driver's command wakes the
node's receive thread, which wakes the node's loop, whose sensors wake the driver's receive
thread, and so on. Where an idle CPU halts (a VM's vCPU does), each hand-over to a thread on
the other, idle CPU waits for that CPU to wake, and the first few hundred microseconds after a
wake-up run slowly (``bench/cpu_wakeup.py``). A simulator node and the process that drives it,
pinned to the same one core (``--cpus``), hand over without waking another CPU.

On one core, a thread that wakes another is by default preempted by it at once, and runs again
only to finish what it was doing before it blocks: two switches where one would do. Under
Linux's ``SCHED_BATCH`` policy (``--batch-scheduling``) a woken thread waits until the running
one blocks. That suits a lockstep loop, where every thread blocks right after handing over,
and not a robot in real time, whose commands should preempt whatever runs.
``bench/zenoh_loop.py`` measures lockstep both ways.

``--keep-cpus-awake`` removes the wake-ups instead: it asks Linux (PM QoS, through
``/dev/cpu_dma_latency``) for CPUs that leave idle at once, so an idle CPU polls instead of
halting, and a thread woken on it starts without the slow first few hundred microseconds. The
request holds for every CPU while the process runs and ends with it; an idle CPU then burns
power, and a VM's vCPU burns host time.
"""

from __future__ import annotations

import os
import struct
from typing import BinaryIO

from robot_bridge.errors import UserError


def usable_cores() -> int:
    """The CPUs this process may run on (its affinity, as --cpus or taskset set it)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def parse_cpus(text: str) -> frozenset[int]:
    """CPU numbers from a list like ``0``, ``0,2`` or ``0-3``; ValueError with the reason if malformed."""
    cpus: set[int] = set()
    for part in text.split(","):
        first, dash, last = part.strip().partition("-")
        if not first.isdigit() or (dash and not last.isdigit()):
            raise ValueError(f"expected CPU numbers like 0, 0,2 or 0-3, got {text!r}")
        low, high = int(first), int(last) if dash else int(first)
        if high < low:
            raise ValueError(f"the range {part.strip()!r} runs backwards")
        cpus.update(range(low, high + 1))
    return frozenset(cpus)


def _every_thread(apply) -> None:
    """``apply(thread_id)`` to each of this process's threads: those already running (numpy's,
    zenoh's) as well as this one. Threads started later inherit what it set."""
    for thread_id in os.listdir("/proc/self/task"):
        try:
            apply(int(thread_id))
        except ProcessLookupError:  # the thread ended meanwhile
            pass


def pin_process(cpus: frozenset[int]) -> None:
    """Run every thread of this process, and every thread it starts later, on ``cpus`` only."""
    if not hasattr(os, "sched_setaffinity"):
        raise UserError("--cpus needs Linux (this system cannot pin a process to CPUs)")
    present = set(range(os.cpu_count() or 1))
    if not cpus <= present:
        missing = ", ".join(map(str, sorted(cpus - present)))
        raise UserError(f"--cpus: this machine has no CPU {missing} (it has 0-{max(present)})")
    try:
        _every_thread(lambda thread_id: os.sched_setaffinity(thread_id, cpus))
    except OSError as error:  # none of them in this process's cpuset
        raise UserError(f"--cpus: cannot run on CPU {', '.join(map(str, sorted(cpus)))} ({error.strerror})") from None


def batch_scheduling(enabled: bool = True) -> None:
    """Put every thread of this process, and every thread it starts later, under ``SCHED_BATCH``
    (or back under the default policy): woken threads no longer preempt the running one."""
    if not hasattr(os, "SCHED_BATCH"):
        raise UserError("--batch-scheduling needs Linux (this system has no SCHED_BATCH)")
    policy = os.SCHED_BATCH if enabled else os.SCHED_OTHER
    _every_thread(lambda thread_id: os.sched_setscheduler(thread_id, policy, os.sched_param(0)))


CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


def keep_cpus_awake(device: str = CPU_LATENCY_DEVICE) -> BinaryIO:
    """Ask the kernel to keep every CPU out of idle states that take any time to leave, for as
    long as the returned file stays open (the kernel drops the request when it is closed, or
    when the process exits)."""
    try:
        request = os.fdopen(os.open(device, os.O_WRONLY), "wb", buffering=0)  # a device: never create a file
    except OSError as error:
        hint = " (it takes root, or write access to that device)" if isinstance(error, PermissionError) else ""
        raise UserError(f"--keep-cpus-awake: cannot open {device}: {error.strerror}{hint}") from None
    try:
        request.write(struct.pack("i", 0))  # the longest wake-up latency allowed, in microseconds
    except OSError as error:
        request.close()
        raise UserError(f"--keep-cpus-awake: {device} refused the request: {error.strerror}") from None
    return request


def cpu_latency_limit(device: str = CPU_LATENCY_DEVICE) -> int:
    """The longest CPU wake-up latency that the kernel now allows, in microseconds, over every request."""
    with open(device, "rb") as current:
        return struct.unpack("i", current.read(4))[0]
