"""What a benchmark ran on, for its JSON line."""

from __future__ import annotations

import os
import platform


def describe() -> dict[str, object]:
    model, flags = platform.processor() or platform.machine(), set()
    try:
        with open("/proc/cpuinfo") as cpuinfo:
            for line in cpuinfo:
                if line.startswith("model name") and model in ("", platform.machine()):
                    model = line.split(":", 1)[1].strip()
                elif line.startswith("flags"):
                    flags = set(line.split(":", 1)[1].split())
                    break
    except OSError:
        pass
    try:
        with open("/sys/devices/system/cpu/cpuidle/current_driver") as driver:
            idle = driver.read().strip()
    except OSError:
        idle = "none"
    return {"cpu": model, "cores": os.cpu_count(), "amx_bf16": "amx_bf16" in flags, "cpuidle_driver": idle}


def cpus_kept_awake():
    """``--keep-cpus-awake``'s request, open (a context manager: it holds until closed), or the
    reason it cannot be made on this machine, as a string."""
    from robot_bridge.errors import UserError
    from robot_bridge.scheduling import keep_cpus_awake

    try:
        return keep_cpus_awake()
    except UserError as error:
        return str(error)
