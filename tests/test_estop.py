"""The e-stop a person can press: any well-formed Bool true latches the stop, from a plain
``z_put``, a ROS 2 node's sample or ``dqnbot estop``; only a release with dqnbot's attachment
lets the robot drive again."""

import time

import pytest
import zenoh

from conftest import commander, wait_until
from robot_bridge import protocol
from robot_bridge.session import SessionOptions, open_session
from test_bridge import ACTIONS, bridge, video  # noqa: F401  (fixtures)
from test_zenoh import node_in_thread  # noqa: F401  (fixture)

CDR_TRUE = protocol.encode(protocol.Flag(True))[0]
CDR_FALSE = protocol.encode(protocol.Flag(False))[0]


def _put(endpoint, payload: bytes, encoding: str | None = None) -> None:
    """One sample on the e-stop's key as another tool sends it: no dqnbot attachment."""
    with open_session(SessionOptions(connect=(endpoint,))) as session:
        publisher = session.declare_publisher(protocol.Keys().estop)
        assert wait_until(lambda: publisher.matching_status.matching)
        publisher.put(payload, **({} if encoding is None else {"encoding": zenoh.Encoding(encoding)}))
        publisher.undeclare()


def test_the_stop_tells_a_stop_from_anything_else():
    stops = [b"true", b"TRUE\n", b" 1 ", CDR_TRUE, CDR_TRUE + b"\0\0\0", b"\x00\x00\x00\x00\x01"]  # text, CDR LE (padded), CDR BE
    others = [b"false", b"0", b"", b"truth", CDR_FALSE, CDR_TRUE[:4], b"\x00\x01\x00\x00\x02", b"\x00\x01\x00\x00\x01\x07", b"\xff\xff\x00\x00\x01"]
    assert [protocol.asks_to_stop(p) for p in stops] == [True] * len(stops)
    assert [protocol.asks_to_stop(p) for p in others] == [False] * len(others)


@pytest.mark.parametrize("payload, encoding", [
    (b"true", None),  # z_put -k dqnbot/estop -p true
    (b"true", "text/plain"),
    (CDR_TRUE, None),  # a ROS 2 std_msgs/Bool through zenoh-bridge-ros2dds: CDR, no attachment
    (CDR_TRUE + b"\0\0\0", "application/cdr"),
])  # fmt: skip
def test_a_plain_put_of_true_stops_the_bridge_and_only_a_proper_release_frees_it(endpoint, bridge, payload, encoding):  # noqa: F811
    node, pins, _ = bridge
    session, send = commander(endpoint)
    try:
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        assert wait_until(lambda: pins[0].state > 0.3)
        _put(endpoint, payload, encoding)
        assert wait_until(lambda: max(p.state for p in pins) == 0, timeout=1.0)
        assert node.gate.estopped and node.counters.rejected == 0
        for release in (b"false", CDR_FALSE):  # a release without dqnbot's attachment is refused, and counted
            _put(endpoint, release)
        assert wait_until(lambda: node.counters.by_topic.get("estop") == 2)
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        time.sleep(0.2)
        assert node.gate.estopped and max(p.state for p in pins) == 0
        send("estop", protocol.Flag(False))
        send("cmd_vel", protocol.Command(*ACTIONS[0]))
        assert wait_until(lambda: pins[0].state > 0.3)
    finally:
        session.close()


def test_dqnbot_estop_latches_and_releases_the_bridge(endpoint, bridge, capsys):  # noqa: F811
    from agent.cli import main

    node, pins, _ = bridge
    assert main(["estop", "--connect", endpoint]) == 0
    assert wait_until(lambda: node.gate.estopped, timeout=2.0)
    assert "STOP latched" in capsys.readouterr().out
    assert main(["estop", "--release", "--connect", endpoint]) == 0
    assert wait_until(lambda: not node.gate.estopped, timeout=2.0)


def test_dqnbot_estop_says_when_no_robot_listened(endpoint, capsys):
    from agent.cli import main

    with open_session(SessionOptions(listen=(endpoint,))):  # a peer, but no robot on it
        assert main(["estop", "--connect", endpoint, "--timeout", "0.5"]) == 2
    assert "no robot listened" in capsys.readouterr().err


def test_a_plain_put_of_true_stops_the_simulator_too(endpoint, node_in_thread):  # noqa: F811
    _put(endpoint, b"true")
    assert wait_until(lambda: node_in_thread.gate.estopped, timeout=2.0)
