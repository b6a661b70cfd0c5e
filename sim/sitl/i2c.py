"""An I2C bus of simulated VL53L0X sensors, each behind its XSHUT pin: what the bridge's own
VL53L0X driver talks to in SITL and in tests.

Each device answers the registers ``robot_bridge.drivers.VL53L0X`` uses as the datasheet says:
it sits at 0x29 after power-up (XSHUT high), moves to the address written to 0x8A, and, once
started, measures ``distance_mm()`` once per ``ranging_time_s`` (single shot or back to back),
raising its interrupt status until that is cleared. A device that is not powered, or whose
``answering`` is False (a loose wire), does not acknowledge: the bus raises errno 121, as
Linux's i2c-dev does.
"""

from __future__ import annotations

import errno
import time
from collections.abc import Callable

DEFAULT_ADDRESS = 0x29
SYSRANGE_START, INTERRUPT_CLEAR, INTERRUPT_STATUS, RANGE_HIGH, ADDRESS = 0x00, 0x0B, 0x13, 0x1E, 0x8A
POWER_ON = {0xC0: 0xEE, 0x91: 0x3C, INTERRUPT_STATUS: 0x00, SYSRANGE_START: 0x00}
TIMING_BUDGET_S = 0.033  # the VL53L0X's default measurement timing budget


class SimulatedVL53L0X:
    def __init__(self, xshut_pin, distance_mm: int | Callable[[], int], ranging_time_s: float = TIMING_BUDGET_S, clock=time.monotonic):
        self.xshut_pin = xshut_pin
        self.distance_mm = distance_mm if callable(distance_mm) else (lambda: distance_mm)
        self.ranging_time_s, self.clock = ranging_time_s, clock
        self.answering = True
        self.measurements = 0
        self._power_on()

    def _power_on(self) -> None:
        self.address = DEFAULT_ADDRESS
        self.registers = dict(POWER_ON)
        self.page1: dict[int, int] = {}
        self.mode = 0  # 0 idle, 1 single shot, 2 back to back
        self.done_at = float("inf")  # when the measurement under way finishes
        self.was_powered = True

    def acknowledges(self, address: int) -> bool:
        powered = bool(self.xshut_pin.state)
        if not powered:
            self.was_powered = False
        elif not self.was_powered:  # XSHUT went high again: a fresh power-up
            self._power_on()
        return powered and self.answering and self.address == address

    def _paged(self, register: int) -> bool:
        """With 0xFF set to 1, low registers are another page (the stop-variable dance uses it)."""
        return register not in (0xFF, 0x80) and self.registers.get(0xFF, 0) == 0x01

    def _finish_measurements(self) -> None:
        now = self.clock()
        if now < self.done_at:
            return
        mm = int(self.distance_mm())
        self.registers[RANGE_HIGH], self.registers[RANGE_HIGH + 1] = mm >> 8, mm & 0xFF
        self.registers[INTERRUPT_STATUS] = 0x07
        self.measurements += 1
        if self.mode == 2:  # the next one began as this one ended (or now, if nobody read for a while)
            self.done_at = max(self.done_at + self.ranging_time_s, now)
        else:
            self.mode, self.done_at = 0, float("inf")
            self.registers[SYSRANGE_START] = 0x00  # the start bit clears when the single shot is done

    def write(self, register: int, value: int) -> None:
        if self._paged(register):
            self.page1[register] = value
            return
        if register == ADDRESS:
            self.address = value & 0x7F
        elif register == SYSRANGE_START and value in (0x01, 0x02):
            if value == 0x01 and self.mode == 2:  # a single-shot write stops back-to-back ranging
                self.mode, self.done_at = 0, float("inf")
                return
            self.mode, self.done_at = value, self.clock() + self.ranging_time_s
        elif register == INTERRUPT_CLEAR and value == 0x01:
            self.registers[INTERRUPT_STATUS] = 0x00
        self.registers[register] = value

    def read(self, register: int) -> int:
        if self._paged(register):
            return self.page1.get(register, 0)
        self._finish_measurements()
        return self.registers.get(register, 0)


class SimulatedI2CBus:
    """smbus2.SMBus's byte and block calls, answered by the device at the address."""

    def __init__(self, devices: list[SimulatedVL53L0X]):
        self.devices = devices
        self.transactions = 0

    def _device(self, address: int) -> SimulatedVL53L0X:
        answering = [d for d in self.devices if d.acknowledges(address)]
        if len(answering) != 1:
            raise OSError(errno.EREMOTEIO, f"Remote I/O error: {len(answering)} devices acknowledge 0x{address:02x}")
        self.transactions += 1
        return answering[0]

    def read_byte_data(self, address: int, register: int) -> int:
        return self._device(address).read(register)

    def write_byte_data(self, address: int, register: int, value: int) -> None:
        self._device(address).write(register, value)

    def read_i2c_block_data(self, address: int, register: int, length: int) -> list[int]:
        device = self._device(address)
        return [device.read(register + i) for i in range(length)]

    def close(self) -> None:
        pass
