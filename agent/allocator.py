"""Keep freed memory in the process between DQN updates.

glibc's malloc gives blocks of more than about 128 KB back to the kernel when they are freed
(``munmap``, or trimming the top of the heap). A DQN update allocates and frees some 10 MB of
activations and gradients, so every update faulted those pages in again: 1,400-2,700 page
faults, 15-20 % of a paper-preset update on a 2-vCPU VM. Raising both thresholds lets malloc
reuse the blocks; the process then holds on to its peak working set, which is what a
training process wants.
"""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD = -1  # from glibc's malloc.h
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD = 32 << 20  # glibc's upper limit on 64-bit; larger blocks (the replay buffer) still get their own mapping
TRIM_THRESHOLD = 512 << 20


def keep_freed_memory() -> bool:
    """Tell glibc's malloc to keep freed blocks for reuse. Returns whether it took effect
    (False off Linux, or on a C library without ``mallopt``)."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1 and mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1
