"""Where evaluations run: local processes (the default) or a Ray cluster.

An engine maps a module-level function over a list of argument tuples and returns the
results in order; the caller decides what one task is. ``Engine.splits_steps`` tells
:func:`guider_viz.evaluation.evaluate` whether to hand it one task per recording (local
processes: a recording is opened once) or one per recording-step (Ray: many small tasks
spread over a cluster). Either way the results are the same.
"""

from guider_viz.engines.base import ENGINE_NAMES, Engine, LocalEngine, make_engine
from guider_viz.engines.ray_engine import RayEngine

__all__ = ["ENGINE_NAMES", "Engine", "LocalEngine", "RayEngine", "make_engine"]
