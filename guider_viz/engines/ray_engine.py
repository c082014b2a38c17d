"""The Ray engine: tasks on a local Ray (started and stopped here) or on a running cluster.

Ray is an optional extra (``pip install 'guider-viz[ray]'``) imported only when this engine
starts. On a cluster every node needs guider-viz installed and the recordings, the label
database and the replay cache at the same paths (a shared folder); results come back as
Ray objects.
"""

from __future__ import annotations

import logging
from typing import Any, Callable, Sequence

from guider_viz.engines.base import Done, Engine
from guider_viz.errors import ConfigError, GuiderVizError

#: Object store of a local Ray: results are small records, so a small store is enough.
LOCAL_OBJECT_STORE_BYTES = 200 * 1024 * 1024
MISSING_RAY = "the Ray engine needs Ray, an optional extra: pip install 'guider-viz[ray]'"


def import_ray() -> Any:
    """The ``ray`` module, or a GuiderVizError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise GuiderVizError(MISSING_RAY) from None
    return ray


class RayEngine(Engine):
    """One Ray task per evaluation task. Without ``address`` it starts a local Ray with ``num_cpus``
    workers (default: every core) and stops it on close; with one it joins that cluster ("auto": the
    one this machine belongs to) and only disconnects on close.

    Evaluations give it a task per recording-step (``per_step``, the default: the most parallel; a worker
    keeps the recordings of its last tasks open, so the steps of one recording read its joint states,
    TF and Joy once per worker: see guider_viz/engines/worker.py), or a task per recording.
    """

    def __init__(
        self,
        address: str | None = None,
        num_cpus: int | None = None,
        object_store_bytes: int = LOCAL_OBJECT_STORE_BYTES,
        per_step: bool = True,
    ) -> None:
        self.splits_steps = per_step
        if address is not None and num_cpus is not None:
            raise ConfigError("--ray-cpus sizes a local Ray; a cluster joined with --address has its own")
        if num_cpus is not None and num_cpus < 1:
            raise ConfigError(f"--ray-cpus must be >= 1, not {num_cpus}")
        self.address = address
        self._ray = import_ray()
        self._started = False
        if self._ray.is_initialized():
            return  # a Ray this process already runs in (tests, notebooks): use it, leave it running
        options: dict[str, Any] = {"logging_level": logging.WARNING, "include_dashboard": False}
        if address is None:
            options.update(num_cpus=num_cpus, object_store_memory=object_store_bytes)
        try:
            self._ray.init(address=address, **options)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            where = f"the Ray cluster at {address}" if address else "a local Ray"
            raise GuiderVizError(f"cannot start or join {where}: {exc}") from None
        self._started = True

    def describe(self) -> str:
        cpus = int(self._ray.cluster_resources().get("CPU", 0))
        where = f"Ray at {self.address}" if self.address else "local Ray"
        return f"{where}, {cpus} CPUs, a task per {'step' if self.splits_steps else 'recording'}"

    def map(self, function: Callable[..., Any], tasks: Sequence[tuple], done: Done | None = None) -> list[Any]:
        ray = self._ray
        remote = ray.remote(function)
        pending = {remote.remote(*task): i for i, task in enumerate(tasks)}
        results: list[Any] = [None] * len(tasks)
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    results[i] = ray.get(ref)
                    if done:
                        done(i)
        except ray.exceptions.RayTaskError as exc:
            for ref in pending:
                ray.cancel(ref)
            if isinstance(exc.cause, GuiderVizError):
                raise exc.cause from None  # a bad recording or config: the same one-line error as locally
            raise
        return results

    def close(self) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False
