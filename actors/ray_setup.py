"""The Ray settings the rollout data flow runs under, and the one way the project starts Ray with them."""
from __future__ import annotations

import contextlib
import os
import socket
import time
from typing import Any

import ray
from ray._private import ray_constants  # no public switch keeps a local node on loopback (see below)

LOOPBACK = "127.0.0.1"


class ClusterUnreachable(ConnectionError):
    """No Ray cluster answers at the given address within the time allowed; the message says why."""


def ray_system_config() -> dict[str, Any]:
    """Trajectory batches (about 1 MB at the default preset) go back to the caller inside the reply instead
    of through the object store. A fresh dict each call: ``ray.init(_system_config=...)`` adds its own
    keys to the one it is given. ``deploy/cluster.yaml`` passes the same to ``ray start --head``."""
    return {"max_direct_call_object_size": 8 * 1024 * 1024}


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


def check_reachable(address: str, timeout: float) -> None:
    """Raise :class:`ClusterUnreachable` unless ``HOST:PORT`` accepts a TCP connection within ``timeout``
    seconds (retried: a head that is starting may not listen yet). Ray itself retries an unreachable
    address for a long time; this bounds it."""
    host, sep, port_text = address.removeprefix("ray://").rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ClusterUnreachable(f"--address {address!r}: expected auto or [ray://]HOST:PORT")
    deadline = time.monotonic() + timeout
    while True:
        try:
            socket.getaddrinfo(host, int(port_text), type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            raise ClusterUnreachable(f"--address {address}: cannot resolve {host!r} ({exc.strerror})") from exc
        left = deadline - time.monotonic()
        try:
            with socket.create_connection((host, int(port_text)), timeout=max(min(left, 5.0), 0.1)):
                return
        except OSError as exc:
            why = exc.strerror or type(exc).__name__
        if time.monotonic() + 0.5 > deadline:
            raise ClusterUnreachable(f"--address {address}: no Ray cluster answered within {timeout:g} s "
                                     f"({why})")
        time.sleep(0.5)


def start_ray(address: str | None = None, num_cpus: int = 2, log_to_driver: bool = False,
              namespace: str | None = None, connect_timeout: float = 30.0) -> bool:
    """Start Ray unless it runs already; True if started here (the caller then shuts it down).

    Without ``address``: always a fresh single-node Ray of our own (``address="local"``), even where a
    ``ray start`` cluster runs on this machine, with :func:`ray_system_config`, bound to loopback (GCS,
    raylet, workers and agents listen on 127.0.0.1 only; no dashboard). With ``address`` (``auto`` or
    HOST:PORT): join that cluster, which runs with its own settings; a HOST:PORT that does not answer
    within ``connect_timeout`` seconds raises :class:`ClusterUnreachable`."""
    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address == "auto":
        address = find_auto_address()
        try:
            check_reachable(address, connect_timeout)
        except ClusterUnreachable as exc:
            raise ClusterUnreachable(f"--address auto found {address}, which does not answer: {exc}") from None
    elif address:
        check_reachable(address, connect_timeout)
        ray.init(address=address, log_to_driver=log_to_driver, namespace=namespace)
    else:
        with _loopback_node_address():
            ray.init(address="local", num_cpus=num_cpus, include_dashboard=False, log_to_driver=log_to_driver,
                     configure_logging=False, namespace=namespace, _node_ip_address=LOOPBACK,
                     _system_config=ray_system_config())
    return True


@contextlib.contextmanager
def _loopback_node_address():
    """Let ``ray.init(_node_ip_address="127.0.0.1")`` keep loopback. On Linux Ray replaces a loopback node
    address by the machine's outward one (for clusters); the switch it has for single-machine platforms
    (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``, read once at import) is set only while the local node starts.
    Ray's servers listen on 127.0.0.1 alone when the node address is loopback."""
    previous = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = previous
