"""The Ray backend of `harvest simulate` (optional extra ``[ray]``).

Scenes are Ray tasks running the same :func:`harvest.sim.scene.run_scene` with the same seeds as the
local backend, so the rows are the same. A task whose worker dies is retried once by Ray
(``max_retries=1``), then recorded as an error row. Robot models and the ONNX session are cached
per worker process (``load_robot`` / the perception session caches), so they load once per worker.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from harvest.errors import MissingDependencyError


def _ray():
    try:
        import ray
    except ImportError:
        raise MissingDependencyError("ray", "ray") from None
    return ray


def run_ray(todo: list[int], opts: Any, done: Callable[[dict[str, Any]], None]) -> None:
    from harvest.sim.scene import error_row  # numpy & co. load in the driver only (workers: _scene_task)

    ray = _ray()
    started = False
    if not ray.is_initialized():
        kw: dict[str, Any] = {"log_to_driver": False, "include_dashboard": False}
        if opts.address:
            kw["address"] = opts.address
        else:
            kw["num_cpus"] = opts.workers
        ray.init(**kw)
        started = True
    try:
        task = ray.remote(num_cpus=1, max_retries=1)(_scene_task)
        pending = {task.remote(s, opts.robot, opts.use_labels, opts.method, opts.split, opts.looks, opts.look,
                               opts.rail): s for s in todo}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                seed = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except Exception as e:  # the worker died twice (or Ray failed the task)
                    row = error_row(seed, opts.robot, f"ray task failed after a retry: {type(e).__name__}")
                    row["worker"] = {"pid": None, "attempt": 2}
                done(row)
    finally:
        if started:
            ray.shutdown()


# 8 parameters: a Ray task: plain values only (it is pickled)
def _scene_task(seed: int, robot: str, use_labels: bool, method: str | None, split: str = "all",
                looks: int = 2, look: str = "auto", rail: bool = False) -> dict[str, Any]:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from harvest.sim.scene import run_scene

    return run_scene(seed, robot, use_labels, method, split, looks, 1, look, rail)
