"""The command gate: which commands the motors obey, and when they must stop instead."""

from __future__ import annotations

import time
from dataclasses import dataclass

from robot_bridge.protocol import Command, Freshness, Meta


@dataclass
class GateState:
    linear: float = 0.0
    angular: float = 0.0
    stopped_by: str = "no command yet"  # "" while driving


class CommandGate:
    """Fresh, in-order commands pass; the e-stop latches a stop until cleared; without a fresh
    command for ``watchdog_s`` the output is a stop."""

    def __init__(self, watchdog_s: float, max_age_s: float | None, clock=time.monotonic):
        self.watchdog_s = watchdog_s
        self.freshness = Freshness(max_age_s)
        self.clock = clock
        self.estopped = False
        self.last_command_at = -float("inf")
        self.command = Command(0.0, 0.0)
        self.watchdog_stops = 0
        self._was_driving = False

    def offer(self, command: Command, meta: Meta) -> bool:
        """A decoded cmd_vel sample; True if it was accepted."""
        if not self.freshness.accept(meta):
            return False
        self.command = command
        self.last_command_at = self.clock()
        return True

    def set_estop(self, engaged: bool) -> None:
        self.estopped = engaged

    def output(self) -> GateState:
        if self.estopped:
            return GateState(stopped_by="e-stop")
        if self.clock() - self.last_command_at > self.watchdog_s:
            if self._was_driving:
                self.watchdog_stops += 1
                self._was_driving = False
            return GateState(stopped_by="no fresh command (watchdog)" if self.last_command_at > -float("inf") else "no command yet")
        self._was_driving = True
        return GateState(self.command.linear, self.command.angular, "")
