"""The engine interface and the local engine (inline, or a pool of worker processes)."""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Sequence

from guider_viz.errors import ConfigError

#: ``--engine`` choices.
ENGINE_NAMES = ("local", "ray")

#: Called with a task's position in the list once it has finished.
Done = Callable[[int], None]


class Engine:
    """Runs tasks; a context manager that holds whatever it started (processes, a Ray connection)."""

    #: Whether evaluations give it one task per recording-step (True) or per recording (False).
    splits_steps: bool = False

    def map(self, function: Callable[..., Any], tasks: Sequence[tuple], done: Done | None = None) -> list[Any]:
        """``[function(*task) for task in tasks]``, in the order of ``tasks``, calling ``done(i)`` as each finishes."""
        raise NotImplementedError

    def describe(self) -> str:
        """What it runs on, in a few words (for progress lines and benchmark tables)."""
        raise NotImplementedError

    def __enter__(self) -> "Engine":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Release what the engine started (nothing, by default)."""


class LocalEngine(Engine):
    """``jobs`` worker processes on this machine (1: inline, in this process)."""

    def __init__(self, jobs: int = 1) -> None:
        if jobs < 1:
            raise ConfigError(f"--jobs must be >= 1, not {jobs}")
        self.jobs = jobs

    def describe(self) -> str:
        return "local, inline" if self.jobs == 1 else f"local, {self.jobs} processes"

    def map(self, function: Callable[..., Any], tasks: Sequence[tuple], done: Done | None = None) -> list[Any]:
        results: list[Any] = [None] * len(tasks)
        if self.jobs == 1 or len(tasks) <= 1:
            for i, task in enumerate(tasks):
                results[i] = function(*task)
                if done:
                    done(i)
            return results
        with ProcessPoolExecutor(max_workers=min(self.jobs, len(tasks))) as pool:
            futures = {pool.submit(function, *task): i for i, task in enumerate(tasks)}
            for future in as_completed(futures):
                results[futures[future]] = future.result()
                if done:
                    done(futures[future])
        return results


def make_engine(
    name: str, jobs: int = 1, address: str | None = None, cpus: int | None = None, ray_tasks: str | None = None
) -> Engine:
    """The engine ``--engine name`` asks for: ``jobs`` local processes, or Ray (a local one, or the cluster at
    ``address``) with a task per ``ray_tasks`` ("step", the default, or "recording")."""
    if name == "local":
        if address is not None or cpus is not None or ray_tasks is not None:
            raise ConfigError("--address, --ray-cpus and --ray-tasks are Ray options: they need --engine ray")
        return LocalEngine(jobs)
    if name == "ray":
        if jobs != 1:
            raise ConfigError("--jobs sizes the local engine; the Ray engine uses every CPU of its Ray (--ray-cpus)")
        from guider_viz.engines.ray_engine import RayEngine

        if ray_tasks not in (None, "step", "recording"):
            raise ConfigError(f"--ray-tasks is step or recording, not {ray_tasks!r}")
        return RayEngine(address=address, num_cpus=cpus, per_step=ray_tasks != "recording")
    raise ConfigError(f"unknown engine {name!r}; choose from {', '.join(ENGINE_NAMES)}")
