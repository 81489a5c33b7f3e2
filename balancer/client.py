"""The learner's side of the balancer service: start it, step it, settle each batch's reward reports, and
restart it after a crash without losing anything it was told.

Reports have one sender and one route: each rollout actor sends its batch's report straight to the
service and hands the learner, beside the trajectory, the very bytes it sent and the ack. The learner
only waits for the acks; an ack carries the moving averages right after its report, so logging them
costs no call. The client journals every step and report the service was told since the last state it
fetched (``state_dict``, at checkpoints); a restarted service starts from that state and is told the
journal again, reports in the order the lost one applied them. Calls per learner step: ``step`` and
the K acks; ``state_dict`` once per checkpoint.
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import ray

from protocol.messages import decode_weights
from protocol.records import ReportAck, Weights

from .config import BalancerConfig
from .service import start_balancer


class BalancerClient:
    """The balancer actor of one run, started here (see the module docstring).

    ``state``: a service ``state_dict()`` to start from (a checkpoint's). ``on_restart``: called after
    a restarted service is up, before it is told the journal (point the actors at it, rewrite
    endpoints). ``restarts`` counts the restarts; ``handle`` is the current actor. ``wait=False``
    returns as soon as the actor is created, so the caller can start other actors meanwhile; then
    :meth:`wait_started` before the first call.
    """

    def __init__(self, config: BalancerConfig, name: str, namespace: str | None = None,
                 metrics_port: int | None = None, state: Mapping[str, Any] | None = None,
                 on_restart: Callable[[], None] | None = None, wait: bool = True):
        self.name, self.namespace = name, namespace
        self._config, self._metrics_port = config, metrics_port
        self._state = state
        self._journal: list[tuple[str, Any]] = []  # calls since self._state was taken
        self._on_restart = on_restart
        self.restarts = 0
        self.handle = self._start(wait=wait)

    def _start(self, beside_caller: bool = True, wait: bool = True):
        return start_balancer(self._config, name=self.name, namespace=self.namespace,
                              metrics_port=self._metrics_port, state=self._state, beside_caller=beside_caller,
                              wait=wait)

    def wait_started(self) -> None:
        """Return once the service is up (its metrics port bound); Ray's RayActorError if it failed to start."""
        ray.get(self.handle.ping.remote())

    def _call(self, method: str, *args) -> Any:
        try:
            return ray.get(getattr(self.handle, method).remote(*args))
        except ray.exceptions.RayActorError as exc:
            self._restart(exc)
            return ray.get(getattr(self.handle, method).remote(*args))

    def _restart(self, why: Exception) -> None:
        self.restarts += 1
        print(f"balancer service lost ({type(why).__name__}); restarting it from its last saved state and "
              f"the {len(self._journal)} calls since", flush=True)
        try:
            ray.kill(self.handle)
        except Exception:  # already gone
            pass
        # Wherever Ray places it: the caller's node may be the one that was just lost (Ray notices late).
        self.handle = self._start(beside_caller=False)
        if self._on_restart is not None:
            self._on_restart()
        # One caller's tasks run in submission order, so the journal is applied as it was told.
        ray.get([getattr(self.handle, method).remote(arg) for method, arg in self._journal])

    def step(self, learner_step: int) -> Weights:
        """The weights the service publishes for ``learner_step``."""
        weights = decode_weights(self._call("step", learner_step))
        self._journal.append(("step", learner_step))
        return weights

    def settle(self, reports: Sequence[bytes], acks: Sequence[ray.ObjectRef]) -> ReportAck:
        """Wait until the service has applied ``reports`` (the encoded reports of one step's batches,
        ``acks`` the actors' refs of the service's answers) and return the ack of the last one applied:
        its moving averages are those after all of them. Reports that went to a lost service are sent
        again (the service's deduplication applies each at most once)."""
        try:
            answers = ray.get(list(acks))
        except ray.exceptions.RayActorError as exc:
            try:  # the current service may already be a restarted one: then re-sending is enough
                ray.get(self.handle.ping.remote())
            except ray.exceptions.RayActorError:
                self._restart(exc)
            answers = ray.get([self.handle.report.remote(r) for r in reports])
        order = sorted(range(len(reports)), key=lambda i: answers[i].reports_accepted)
        self._journal.extend(("report", reports[i]) for i in order)
        return answers[order[-1]]

    def state_dict(self) -> dict[str, Any]:
        """The service's state, fetched now (a restart from here needs no journal)."""
        state = self._call("state_dict")
        self._state, self._journal = state, []
        return state

    def metrics_address(self) -> str:
        return ray.get(self.handle.metrics_address.remote())

    def close(self) -> None:
        ray.kill(self.handle)
