"""The lowest layer of the hardware, faked: an SMBus with VL53L0X sensors behind XSHUT pins."""

from __future__ import annotations


class FakeVL53L0X:
    """The registers robot_bridge.drivers.VL53L0X uses, behaving as the datasheet says."""

    def __init__(self, xshut_pin, distance_mm: int):
        self.xshut_pin = xshut_pin
        self.distance_mm = distance_mm
        self.address = 0x29
        self.registers = {0xC0: 0xEE, 0x91: 0x3C, 0x13: 0x00, 0x00: 0x00}
        self.page1: dict[int, int] = {}
        self.measurements = 0

    @property
    def powered(self) -> bool:
        return bool(self.xshut_pin.state)

    def _paged(self, register: int) -> bool:
        """With 0xFF set to 1, low registers are another page (the stop-variable dance uses it)."""
        return register not in (0xFF, 0x80) and self.registers.get(0xFF, 0) == 0x01

    def write(self, register: int, value: int) -> None:
        if self._paged(register):
            self.page1[register] = value
            return
        if register == 0x8A:
            self.address = value & 0x7F
        elif register == 0x00 and value == 0x01:  # SYSRANGE_START: a single shot, done at once
            self.registers[0x13] = 0x07
            self.registers[0x1E], self.registers[0x1F] = self.distance_mm >> 8, self.distance_mm & 0xFF
            self.measurements += 1
            return  # the start bit clears when the measurement is done
        elif register == 0x0B and value == 0x01:
            self.registers[0x13] = 0x00
        self.registers[register] = value

    def read(self, register: int) -> int:
        if self._paged(register):
            return self.page1.get(register, 0)
        return self.registers.get(register, 0)


class FakeSMBus:
    def __init__(self, devices: list[FakeVL53L0X]):
        self.devices = devices
        self.transactions = 0

    def _device(self, address: int) -> FakeVL53L0X:
        answering = [d for d in self.devices if d.powered and d.address == address]
        if len(answering) != 1:
            raise OSError(121, f"Remote I/O error: {len(answering)} devices at 0x{address:02x}")
        self.transactions += 1
        return answering[0]

    def read_byte_data(self, address: int, register: int) -> int:
        return self._device(address).read(register)

    def write_byte_data(self, address: int, register: int, value: int) -> None:
        self._device(address).write(register, value)

    def read_i2c_block_data(self, address: int, register: int, length: int) -> list[int]:
        device = self._device(address)
        return [device.read(register + i) for i in range(length)]
