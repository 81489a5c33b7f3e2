"""The Ray settings the rollout data flow runs under, and the one way the project starts Ray with them."""
from __future__ import annotations

import contextlib
import os
from typing import Any

import ray
from ray._private import ray_constants  # no public switch keeps a local node on loopback (see below)

from actors.ray_connect import ClusterUnreachable, check_cluster

LOOPBACK = "127.0.0.1"


def ray_system_config() -> dict[str, Any]:
    """Trajectory batches (about 1 MB at the default preset) go back to the caller inside the reply instead
    of through the object store. A fresh dict each call: ``ray.init(_system_config=...)`` adds its own
    keys to the one it is given. ``deploy/cluster.yaml`` passes the same to ``ray start --head``."""
    return {"max_direct_call_object_size": 8 * 1024 * 1024}


def start_ray(address: str | None = None, num_cpus: int = 2, log_to_driver: bool = False,
              namespace: str | None = None, connect_timeout: float = 30.0) -> bool:
    """Start Ray unless it runs already; True if started here (the caller then shuts it down).

    Without ``address``: always a fresh single-node Ray of our own (``address="local"``), even where a
    ``ray start`` cluster runs on this machine, with :func:`ray_system_config`, bound to loopback (GCS,
    raylet, workers and agents listen on 127.0.0.1 only; no dashboard). With ``address`` (``auto`` or
    HOST:PORT): join that cluster, which runs with its own settings; where no Ray cluster answers within
    ``connect_timeout`` seconds (:func:`actors.ray_connect.check_cluster`) or it refuses this client,
    :class:`ClusterUnreachable`."""
    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address:
        # Checked where it was given: Ray itself would replace a loopback host by this machine's outward
        # address, and resolve "auto" to that.
        with _loopback_node_address():
            join = check_cluster(address, connect_timeout)
        try:
            ray.init(address=join, log_to_driver=log_to_driver, namespace=namespace)
        except ConnectionError as exc:  # Ray's own refusal, or a cluster gone since it answered
            raise ClusterUnreachable(f"--address {address}: {exc}") from None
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
    (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER``, read once at import) is set only while the local node starts
    or an --address is checked.
    Ray's servers listen on 127.0.0.1 alone when the node address is loopback."""
    previous = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = previous
