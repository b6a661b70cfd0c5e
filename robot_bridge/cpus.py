"""Pinning a process to CPUs: ``--cpus`` on every command that talks zenoh.

A lockstep loop is a chain of hand-overs between threads: the driver's command wakes the
node's receive thread, which wakes the node's loop, whose sensors wake the driver's receive
thread, and so on. Where an idle CPU halts (a VM's vCPU does), each hand-over to a thread on
the other, idle CPU waits for that CPU to wake, and the first few hundred microseconds after a
wake-up run slowly (``bench/cpu_wakeup.py``). A simulator node and the process that drives it,
pinned to the same one core, hand over without waking another CPU: ``bench/zenoh_loop.py``
measures both ways.
"""

from __future__ import annotations

import os

from robot_bridge.errors import UserError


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


def pin_process(cpus: frozenset[int]) -> None:
    """Run every thread of this process, and every thread it starts later, on ``cpus`` only."""
    if not hasattr(os, "sched_setaffinity"):
        raise UserError("--cpus needs Linux (this system cannot pin a process to CPUs)")
    present = set(range(os.cpu_count() or 1))
    if not cpus <= present:
        missing = ", ".join(map(str, sorted(cpus - present)))
        raise UserError(f"--cpus: this machine has no CPU {missing} (it has 0-{max(present)})")
    for thread_id in os.listdir("/proc/self/task"):  # threads already running (numpy's, zenoh's) as well as this one
        try:
            os.sched_setaffinity(int(thread_id), cpus)
        except ProcessLookupError:  # the thread ended meanwhile
            pass
        except OSError as error:  # none of them in this process's cpuset
            raise UserError(f"--cpus: cannot run on CPU {', '.join(map(str, sorted(cpus)))} ({error.strerror})") from None
