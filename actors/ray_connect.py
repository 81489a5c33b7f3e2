"""The check, bounded in time, that a Ray cluster answers at an ``--address`` before ``ray.init`` joins it:
Ray itself retries for many minutes whatever answers on the port (a silent listener, an HTTP server)."""
from __future__ import annotations

import contextlib
import os
import select
import socket
import subprocess
import sys
import time

# Ray's GCS client, in a child process: it blocks in C++ well past the timeout it is given, where no signal
# handler of ours runs. The parent kills the child at the deadline; the child ends itself when its stdin (a pipe
# from the parent) closes, so it does not outlive a parent ended by a signal.
_GCS_PROBE = """
import os, sys, threading
threading.Thread(target=lambda: (sys.stdin.read(), os._exit(3)), daemon=True).start()
from ray._raylet import InnerGcsClient
print("ready", flush=True)
try:
    InnerGcsClient.standalone(sys.argv[1], None, int(sys.argv[2]))
except Exception as exc:
    print(f"{type(exc).__name__}: {exc}".replace("\\n", " "), flush=True)
    os._exit(1)
print("ok", flush=True)
os._exit(0)
"""
_PROBE_START_LIMIT = 60.0  # seconds for the child's interpreter and Ray's import (not time spent on the cluster)


class ClusterUnreachable(ConnectionError):
    """No Ray cluster answers at the given address within the time allowed; the message says why."""


def find_auto_address() -> str:
    """The HOST:PORT ``ray.init(address="auto")`` would join (``RAY_ADDRESS``, else the cluster
    ``ray start`` recorded, else a running Ray found on this machine); ClusterUnreachable if none.
    Resolved here so that the address can be checked within the connect timeout like a given one."""
    from ray._private.services import canonicalize_bootstrap_address

    try:
        found = canonicalize_bootstrap_address("auto")
    except (ConnectionError, ValueError) as exc:
        raise ClusterUnreachable(f"--address auto: no running Ray cluster found on this machine ({exc}); "
                                 f"start one with `ray start --head` or give HOST:PORT") from None
    if not found:
        raise ClusterUnreachable("--address auto: no running Ray cluster found on this machine")
    return found


def check_cluster(address: str, timeout: float) -> str:
    """The address to give ``ray.init`` once a Ray cluster answers at ``address`` (``auto`` or
    [ray://]HOST:PORT) within ``timeout`` seconds; :class:`ClusterUnreachable` otherwise. First the port must
    accept a TCP connection (retried: a head that is starting may not listen yet), then Ray's GCS must answer
    there. A ray:// address leads to a Ray Client server, not to a GCS: only its TCP port is checked."""
    deadline = time.monotonic() + timeout
    if address == "auto":
        found = find_auto_address()
        label = f"--address auto found {found}, which does not answer within {timeout:g} s"
    else:
        found, label = address, f"--address {address}: no Ray cluster answered within {timeout:g} s"
    client = found.startswith("ray://")
    host, port = _host_and_port(found)
    why = _tcp_problem(host, port, deadline, address)
    if why is None and not client:
        why = _gcs_problem(f"[{host}]:{port}" if ":" in host else f"{host}:{port}", deadline)
        if why is not None and why.startswith("AuthenticationError: "):
            raise ClusterUnreachable(f"--address {address}: the Ray cluster at {host}:{port} refused this client: "
                                     f"{why.removeprefix('AuthenticationError: ')}")
    if why is not None:
        raise ClusterUnreachable(f"{label} ({why})")
    return found


def _host_and_port(address: str) -> tuple[str, int]:
    host, sep, port_text = address.removeprefix("ray://").rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ClusterUnreachable(f"--address {address!r}: expected auto or [ray://]HOST:PORT")
    return host, int(port_text)


def _tcp_problem(host: str, port: int, deadline: float, address: str) -> str | None:
    """None once HOST:PORT accepts a TCP connection (retried until ``deadline``); else why not."""
    while True:
        try:
            socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise ClusterUnreachable(f"--address {address}: cannot resolve {host!r} ({exc.strerror})") from exc
        left = deadline - time.monotonic()
        try:
            with socket.create_connection((host, port), timeout=max(min(left, 5.0), 0.1)):
                return None
        except OSError as exc:
            why = exc.strerror or type(exc).__name__
        if time.monotonic() + 0.5 > deadline:
            return why
        time.sleep(0.5)


def _gcs_problem(dial: str, deadline: float) -> str | None:
    """None once Ray's GCS answers at ``dial`` before ``deadline`` (extended by the probe's own start); else why
    not, one line."""
    child_ms = int((max(deadline - time.monotonic(), 1.0) + _PROBE_START_LIMIT) * 1000)  # not before ours
    child = subprocess.Popen([sys.executable, "-c", _GCS_PROBE, dial, str(child_ms)], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)  # Ray's C++ log lines
    try:
        fd, buffer, started = child.stdout.fileno(), bytearray(), time.monotonic()
        if _read_line(fd, buffer, started + _PROBE_START_LIMIT) != "ready":
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(timeout=1)
            if child.returncode is None:
                return f"Ray's GCS client did not start here within {_PROBE_START_LIMIT:g} s"
            return f"Ray's GCS client ended as it started here (exit status {child.returncode})"
        deadline += time.monotonic() - started
        answer = _read_line(fd, buffer, max(deadline, time.monotonic() + 1.0))
        if answer == "ok":
            return None
        return answer or "the port accepts connections, but no Ray GCS answers there"
    finally:
        if child.poll() is None:
            child.kill()
        child.wait()
        child.stdin.close()
        child.stdout.close()


def _read_line(fd: int, buffer: bytearray, until: float) -> str | None:
    """The next line from ``fd`` (bytes read past it stay in ``buffer``); None if none comes before ``until``."""
    while b"\n" not in buffer:
        left = until - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            return None
        chunk = os.read(fd, 4096)
        if not chunk:
            return None
        buffer += chunk
    line, _, rest = bytes(buffer).partition(b"\n")
    buffer[:] = rest
    return line.decode(errors="replace")
