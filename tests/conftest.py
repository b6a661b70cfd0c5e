import os
import signal
import socket
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# Runs compared for equality must compute alike: torch's threads fixed, not chosen by the
# machine's load at each run's start (agent.train.idle_cores; tests/test_agent_training.py tries that)
os.environ.setdefault("DQNBOT_TORCH_THREADS", str(len(os.sched_getaffinity(0))))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def endpoint():
    """A fresh loopback TCP endpoint for one test."""
    return f"tcp/127.0.0.1:{free_port()}"


def dqnbot_process(*args: str, env_extra: dict | None = None) -> subprocess.Popen:
    env = {**os.environ, **(env_extra or {})}
    return subprocess.Popen([sys.executable, "-m", "agent.cli", *args], cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def wait_until(condition, timeout: float = 10.0, every: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(every)
    return False


def stop_process(process: subprocess.Popen, timeout: float = 20.0) -> None:
    """SIGTERM a dqnbot process and wait for it; one that does not exit fails the test with
    its output and its threads' tracebacks (dqnbot prints them on SIGUSR1)."""
    process.terminate()
    try:
        process.wait(timeout)
        return
    except subprocess.TimeoutExpired:
        process.send_signal(signal.SIGUSR1)
        time.sleep(1.0)
        process.kill()
        output = process.communicate()[0] if process.stdout else ""
        pytest.fail(f"{process.args[3:5]} did not exit within {timeout} s of SIGTERM:\n{output[-6000:]}")


def node_alive(endpoint: str, name: str = "sim", timeout: float = 10.0) -> bool:
    """Whether the node ``name`` announces its liveliness token on ``endpoint`` within ``timeout``."""
    from robot_bridge.protocol import Keys
    from robot_bridge.session import SessionOptions, open_session

    keys = Keys()
    with open_session(SessionOptions(connect=(endpoint,))) as session:

        def alive():
            return [str(reply.ok.key_expr) for reply in session.liveliness().get(keys.alive("*"), timeout=1.0) if reply.ok]

        return wait_until(lambda: keys.alive(name) in alive(), timeout=timeout)


@pytest.fixture
def kill_at():
    """A training callback that raises once the run reaches a step: what a kill leaves behind
    (the checkpoint of the last evaluation, nothing of the step it hit), with no process to kill."""
    from agent.callbacks import Callback

    class KillAt(Callback):
        def __init__(self, step: int):
            self.step = step

        def on_step(self, run) -> bool:
            if run.step >= self.step:
                raise RuntimeError(f"killed at step {run.step}")
            return True

    return KillAt


def commander(endpoint):
    """A session connected to ``endpoint`` and ``send(topic, message, stamp=None)`` for cmd_vel
    and estop, each sample with the next sequence number of one publisher."""
    import zenoh

    from robot_bridge import protocol
    from robot_bridge.session import SessionOptions, open_session

    session = open_session(SessionOptions(connect=(endpoint,)))
    publishers = {
        "cmd_vel": session.declare_publisher(protocol.Keys().cmd_vel, encoding=zenoh.Encoding(protocol.encoding_for(protocol.TWIST_STAMPED))),
        "estop": session.declare_publisher(protocol.Keys().estop, encoding=zenoh.Encoding(protocol.encoding_for(protocol.BOOL))),
    }
    sequencer = protocol.Sequencer()

    def send(topic, message, stamp=None):
        publishers[topic].put(protocol.encode(message)[0], attachment=sequencer.next(stamp).attachment())

    return session, send
