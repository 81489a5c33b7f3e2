"""Process helpers for the fault tests (Linux /proc): the processes a test's own subprocess started."""
from __future__ import annotations

import os
import time
from pathlib import Path


def _parent_and_name(pid: int) -> tuple[int, str] | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    name = stat[stat.index("(") + 1:stat.rindex(")")]
    return int(stat[stat.rindex(")") + 2:].split()[1]), name


def descendants(pid: int) -> dict[int, str]:
    """{pid: process name} of every live descendant of ``pid``."""
    children: dict[int, list[tuple[int, str]]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit() and (info := _parent_and_name(int(entry))) is not None:
            children.setdefault(info[0], []).append((int(entry), info[1]))
    found, todo = {}, [pid]
    while todo:
        for child, name in children.get(todo.pop(), []):
            found[child] = name
            todo.append(child)
    return found


def kill_all(pids) -> None:
    """SIGKILL each of ``pids`` that still runs (pids a test obtained from its own subprocesses)."""
    import signal

    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def wait_for_logged_steps(proc, metrics: Path, steps: int, timeout: float = 180, poll: float = 0.05) -> None:
    """Return once the run of subprocess ``proc`` has logged ``steps`` steps to ``metrics``, it has ended,
    or ``timeout`` seconds have passed."""
    from learner.app.monitoring import read_metrics

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.exists() and len(read_metrics(metrics)) >= steps:
            return
        time.sleep(poll)
