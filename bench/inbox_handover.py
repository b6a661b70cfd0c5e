"""What a node's inbox costs: one sample handed from a writer thread to the reading loop.

Two threads pass a sample back and forth through two inboxes, ``--round-trips`` times; a
round trip is two hand-overs. Compared, in alternating rounds: ``robot_bridge.node.Inbox``
(a deque and a lock), ``queue.SimpleQueue`` (whose timed wait can become endless after a
signal, see ``Inbox``) and ``queue.Queue``. Prints one JSON line: the median round trip
of each, in microseconds, over the rounds' medians.
"""

from __future__ import annotations

import argparse
import json
import queue
import statistics
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import describe  # noqa: E402


class _StdlibQueue:
    """A stdlib queue behind the inbox's two calls."""

    def __init__(self, cls):
        self.queue = cls()

    def put(self, item) -> None:
        self.queue.put(item)

    def get(self, timeout: float):
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None


def round_trip_us(make, round_trips: int) -> float:
    there, back = make(), make()

    def echo() -> None:
        for _ in range(round_trips):
            back.put(there.get(timeout=1.0))

    echoer = threading.Thread(target=echo)
    echoer.start()
    times = []
    for i in range(round_trips):
        start = time.perf_counter()
        there.put(i)
        back.get(timeout=1.0)
        times.append(time.perf_counter() - start)
    echoer.join()
    return 1e6 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--round-trips", type=int, default=5000, help="round trips per round (default 5000)")
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds (default 5)")
    args = parser.parse_args()

    from robot_bridge.node import Inbox

    candidates = {
        "inbox": Inbox,
        "simple_queue": lambda: _StdlibQueue(queue.SimpleQueue),
        "queue": lambda: _StdlibQueue(queue.Queue),
    }
    rounds: dict[str, list[float]] = {name: [] for name in candidates}
    for _ in range(args.rounds):
        for name, make in candidates.items():
            rounds[name].append(round_trip_us(make, args.round_trips))
    result = {"bench": "inbox_handover", **describe(), "round_trips": args.round_trips, "rounds": args.rounds}
    for name, values in rounds.items():
        result[f"{name}_round_trip_us_p50"] = round(statistics.median(values), 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
