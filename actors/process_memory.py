"""The calling process's resident memory (VmRSS) and its peak (VmHWM) in MB, from ``/proc/self/status``, and
handing the C heap's free pages back to the system; stdlib only, so any process of a run can run it cheaply."""
from __future__ import annotations

import ctypes
import functools
import math
from typing import Any

_FIELDS = {"VmRSS:": "rss_mb", "VmHWM:": "peak_rss_mb"}


def process_memory(status_path: str = "/proc/self/status") -> dict[str, float]:
    """``{"rss_mb", "peak_rss_mb"}`` of this process (MB = 2**20 bytes); NaN for each figure the file does not
    give (no ``/proc``, as on macOS). Reads one small file: no RNG, well under a millisecond."""
    figures = dict.fromkeys(_FIELDS.values(), math.nan)
    try:
        with open(status_path) as f:
            for line in f:
                name, _, value = line.partition("\t")
                if name in _FIELDS:
                    figures[_FIELDS[name]] = int(value.split()[0]) / 1024.0  # the kernel gives kB
    except (OSError, ValueError, IndexError):
        pass
    return figures


def memory_of_actor(_instance: Any) -> dict[str, float]:
    """:func:`process_memory` in the form Ray's ``handle.__ray_call__.remote(fn)`` runs inside an actor's
    process (the instance is ignored): how the learner reads the balancer service's memory without the
    balancer package importing this one."""
    return process_memory()


@functools.cache
def _malloc_trim():
    """glibc's ``malloc_trim``, or None where the C library has none (musl, macOS)."""
    try:
        return ctypes.CDLL(None).malloc_trim  # the symbols this process has loaded, the C library's among them
    except (OSError, AttributeError):
        return None


def release_free_heap() -> bool:
    """Return the free pages inside the C heap to the system (glibc ``malloc_trim(0)``); True if it ran.

    The heap only shrinks from its top on its own: pages freed below a chunk still in use stay resident,
    so a process that frees and allocates batch-sized buffers over and over holds more and more free,
    resident memory. This frees nothing in use and costs a walk over the free chunks."""
    trim = _malloc_trim()
    if trim is None:
        return False
    trim(0)
    return True
