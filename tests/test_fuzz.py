"""Every node under hostile input: 1,000 samples per key it subscribes to, from an encoder that
is not the project's own (tests/fuzz.py). Each node keeps running and answering, and its
counters add up to what was sent."""

import json
import threading
import time

import numpy as np
import zenoh

from conftest import commander, wait_until
from fuzz import KINDS, samples
from robot_bridge import protocol
from robot_bridge.session import SessionOptions, open_session
from test_bridge import ACTIONS, bridge, video  # noqa: F401  (fixtures)
from test_runtime import MODEL, FakeRobot
from test_zenoh import _connect_env, _reset_when_up, node_in_thread  # noqa: F401  (fixture)

PER_KEY = 1000


def _fuzz(endpoint, counters, inbox, topics: dict[str, str], first_seq: int) -> None:
    """Publish PER_KEY samples on each topic; wait until the node has counted every one."""
    keys = protocol.Keys()
    with open_session(SessionOptions(connect=(endpoint,))) as attacker:
        for k, (topic, msgtype) in enumerate(topics.items()):
            publisher = attacker.declare_publisher(getattr(keys, topic), congestion_control=zenoh.CongestionControl.BLOCK)  # none lost on the way
            assert wait_until(lambda: publisher.matching_status.matching, timeout=20)
            for _, payload, encoding, attachment in samples(msgtype, PER_KEY, seed=k, first_seq=first_seq):
                publisher.put(payload, encoding=zenoh.Encoding(encoding), attachment=attachment)
            publisher.undeclare()
            assert wait_until(lambda: counters.received(topic) + inbox.overflow >= PER_KEY, timeout=60), (topic, counters)


def _record(node: str, counters, sent: dict[str, int]) -> None:
    """The totals, printed (pytest -s shows them): what was sent, what the node rejected and took."""
    totals = {t: {"sent": n, "rejected": counters.by_topic.get(t, 0), "well-formed": counters.decoded.get(t, 0)} for t, n in sent.items()}
    print(json.dumps({"fuzz": node, **totals}))


def test_the_sim_node_survives_fuzzing_on_cmd_vel_estop_and_reset(endpoint, node_in_thread):  # noqa: F811
    node = node_in_thread
    env = _connect_env(endpoint)
    _reset_when_up(env, seed=1)
    steps = node.stats.steps
    _fuzz(endpoint, node.counters, node.inbox, {"cmd_vel": protocol.TWIST_STAMPED, "estop": protocol.BOOL}, first_seq=env.sequencer.seq + 1)
    for topic in ("cmd_vel", "estop"):
        assert node.counters.received(topic) == PER_KEY and node.inbox.overflow == 0
        good = PER_KEY // len(KINDS) * (3 if topic == "estop" else 1)  # a Bool has no numbers or strings to abuse
        assert node.counters.decoded[topic] >= good
    assert node.stats.steps > steps  # the well-formed commands stepped it, absurd ones clamped
    x, y, _ = node.env.sim.poses()[0]
    assert 0 < x < 3 and 0 < y < 3
    with open_session(SessionOptions(connect=(endpoint,))) as asker:
        rng = np.random.default_rng(0)
        for _ in range(PER_KEY // 10):  # the reset queryable: garbage requests are refused, not fatal
            replies = list(asker.get(protocol.Keys().reset, payload=rng.bytes(int(rng.integers(1, 60))), timeout=2.0))
            assert replies and all(reply.err is not None for reply in replies)
    assert node.counters.by_topic["reset"] == PER_KEY // 10
    _record("sim", node.counters, {"cmd_vel": PER_KEY, "estop": PER_KEY, "reset": PER_KEY // 10})
    env.sequencer = protocol.Sequencer()  # the node starts its sequence over at the reset below
    observation, _ = env.reset(seed=2)  # still answering, correctly
    observation, reward, *_ = env.step(0)
    assert observation["camera"].shape == (30, 50, 3) and reward in (10.0, 0.0, 9.0, -20.0)
    env.close()


def test_the_bridge_survives_fuzzing_and_still_obeys_a_good_command(endpoint, bridge):  # noqa: F811
    node, pins, _ = bridge
    _fuzz(endpoint, node.counters, node.inbox, {"cmd_vel": protocol.TWIST_STAMPED, "estop": protocol.BOOL}, first_seq=10**6)
    for topic in ("cmd_vel", "estop"):
        assert node.counters.received(topic) == PER_KEY and node.inbox.overflow == 0
    _record("bridge", node.counters, {"cmd_vel": PER_KEY, "estop": PER_KEY})
    assert max(abs(d) for d in node.duty) <= 1.0
    assert not node.gate.estopped
    session, send = commander(endpoint)
    try:
        send("cmd_vel", protocol.Command(*ACTIONS[3]))  # its sequence starts over; the stamp is fresh
        node.gate.freshness.restart()
        send("cmd_vel", protocol.Command(*ACTIONS[3]))
        assert wait_until(lambda: pins[1].state > 0.3)  # backward: the left backward pin, as before the fuzz
    finally:
        session.close()


def test_the_runtime_survives_fuzzing_on_camera_scan_and_collision(endpoint):
    from agent.runtime import OnnxPolicy, Runtime

    robot = FakeRobot(endpoint)
    with open_session(SessionOptions(connect=(endpoint,))) as session:
        runtime = Runtime(session, protocol.Keys(), OnnxPolicy(MODEL), status_every_s=0)
        stop = threading.Event()
        thread = threading.Thread(target=runtime.run, kwargs={"should_stop": stop.is_set})
        thread.start()
        try:
            assert wait_until(lambda: (robot.publish() or True) and runtime.stats.decisions >= 3, timeout=30, every=0.1)
            topics = {"camera": protocol.IMAGE, "scan": protocol.LASER_SCAN, "collision": protocol.BOOL}
            time.sleep(0.5)  # the robot has stopped: its last frames are in before the count starts
            since = _Since(runtime.counters)
            _fuzz(endpoint, since, runtime.inbox, topics, first_seq=10**6)
            assert thread.is_alive()
            for topic in topics:
                assert since.received(topic) == PER_KEY and runtime.inbox.overflow == 0
            _record("runtime", since, dict.fromkeys(topics, PER_KEY))
            decisions = runtime.stats.decisions
            robot.seq = 10**7  # past every sequence number the fuzz used
            assert wait_until(lambda: (robot.publish() or True) and runtime.stats.decisions > decisions, timeout=10, every=0.1)
        finally:
            stop.set()
            thread.join(10)
            runtime.close()
            robot.close()


class _Since:
    """A node's counters less what they held before the fuzz (the runtime had seen good frames)."""

    def __init__(self, counters):
        self.counters = counters
        self.rejected_before, self.decoded_before = dict(counters.by_topic), dict(counters.decoded)

    @property
    def by_topic(self) -> dict:
        return {t: n - self.rejected_before.get(t, 0) for t, n in self.counters.by_topic.items()}

    @property
    def decoded(self) -> dict:
        return {t: n - self.decoded_before.get(t, 0) for t, n in self.counters.decoded.items()}

    def received(self, topic: str) -> int:
        return self.by_topic.get(topic, 0) + self.decoded.get(topic, 0)
