"""Offline pick simulations: generate a plant, render it, plan from the frame exactly as
`harvest plan` does, and verify against the exact ground truth.

Each scene's row is written atomically to ``OUT/scenes/<seed>.json`` the moment it finishes, so a
killed run loses nothing and a rerun skips what is done; ``OUT/results.jsonl`` is rebuilt from
those rows (atomically) as the batch goes.
"""

from __future__ import annotations

import json
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from harvest.errors import HarvestError
from harvest.geometry import closest_on_segment
from harvest.io import write_atomic, write_json
from harvest.types import SceneGeometry

FAILURES = ("no_detection", "wrong_target", "ik", "planner", "collision", "limits", "missed_cut", "error")
"""The failure taxonomy of a simulated pick (``none`` when it succeeded)."""

_STATUS_FAILURE = {
    "no_detection": "no_detection",
    "no_cut_pose": "ik",
    "ik_failed": "ik",
    "start_invalid": "planner",
    "planner_failed": "planner",
    "timing_failed": "planner",
    "validation_failed": "collision",
}
RESULTS_EVERY_S = 10.0
"""How often results.jsonl is rebuilt from the per-scene rows during a batch [s]."""
SOFT_PARTS = ("leaf",)
"""Parts the arm may push aside: contact is recorded (``leaf_contact``) but is no failure."""
CUT_CAPTURE = 0.010
"""The cutter closes on the true peduncle when its TCP at the cut is within this of the true
P3-P4 segment: the open jaws (30 mm apart, 40 mm deep) capture a 4 mm peduncle that far off
centre. From frames, perception error decides this; from labels the planner's 5 mm holds [m]."""
WRONG_TARGET_DIST = 0.04
"""A chosen detection whose P3 is farther than this from every true P3 names no real bunch [m]."""


@dataclass(frozen=True)
class SimOptions:
    scenes: int
    seed: int
    robot: str
    out: Path
    workers: int = 2
    use_labels: bool = False
    method: str | None = None
    backend: str = "local"
    address: str | None = None
    parquet: bool = False

    def validate(self) -> None:
        if self.scenes < 1:
            raise HarvestError(f"must be >= 1, got {self.scenes}", field="--scenes")
        if self.workers < 1:
            raise HarvestError(f"must be >= 1, got {self.workers}", field="--workers")
        if self.backend not in ("local", "ray"):
            raise HarvestError(f"'{self.backend}' is not valid (valid: local, ray)", field="--backend")


def run_scene(seed: int, robot_name: str, use_labels: bool = False, method: str | None = None) -> dict[str, Any]:
    """One simulated pick. Never raises: a crash becomes an 'error' row."""
    try:
        return _run_scene(seed, robot_name, use_labels, method)
    except Exception as e:  # a scene that raises must not stop the batch
        return {
            "seed": seed,
            "robot": robot_name,
            "status": "error",
            "failure": "error",
            "reason": f"{type(e).__name__}: {e}",
            "traceback": traceback.format_exc(limit=4),
        }


def _run_scene(seed: int, robot_name: str, use_labels: bool, method: str | None) -> dict[str, Any]:
    from harvest.pipeline import load_pipeline_config, plan_pick
    from harvest.robot import load_robot
    from harvest.scene.dataset import make_scene
    from harvest.types import PlanStatus
    from harvest.verify import verify_trajectory

    robot = load_robot(robot_name)
    cfg = load_pipeline_config()
    if method:
        cfg = replace(cfg, method=method)
    t0 = time.perf_counter()
    plant, rendered = make_scene(seed)
    render_ms = (time.perf_counter() - t0) * 1e3
    frame = rendered.frame
    plan = plan_pick(frame, robot, None, cfg, use_labels=use_labels)
    labels = frame.labels.bunches if frame.labels else ()
    row: dict[str, Any] = {
        "seed": seed,
        "robot": robot_name,
        "use_labels": use_labels,
        "n_bunches": len(labels),
        "n_detections": len(plan.detections),
        "status": plan.status.value,
        "reason": plan.reason,
        "target": plan.target,
        "timings_ms": {"render": round(render_ms, 3), **{k: round(float(v), 3) for k, v in plan.timings_ms.items()}},
    }
    # Which true bunch did we aim at? Match the chosen detection's P3 (camera frame).
    true_idx = None
    if plan.target is not None and labels:
        p3 = plan.detections[plan.target].kpts3d.get("P3")
        if p3 is not None:
            d = [np.linalg.norm(b.kpts3d["P3"] - p3) if "P3" in b.kpts3d else np.inf for b in labels]
            true_idx = int(np.argmin(d))
            row["target_p3_error_mm"] = round(float(d[true_idx]) * 1e3, 3)
            if d[true_idx] > WRONG_TARGET_DIST:
                true_idx = None
    row["true_target"] = true_idx
    if true_idx is not None:
        b = labels[true_idx]
        row["pose_class"] = plant.bunches[true_idx].pose_class
        row["occlusion"] = round(sum(v != "visible" for v in b.visibility.values()) / max(1, len(b.visibility)), 4)
    if plan.status != PlanStatus.OK:
        row["failure"] = "wrong_target" if plan.target is not None and true_idx is None else _STATUS_FAILURE.get(plan.status.value, "planner")
        return row
    if true_idx is None:
        row["failure"] = "wrong_target"
        return row
    assert plan.motion is not None and plan.motion.trajectory is not None and plan.motion.cut is not None
    traj = plan.motion.trajectory
    truth = plant.bunches[true_idx].keypoints
    cut_true = closest_on_segment(plan.motion.cut.point, truth["P3"], truth["P4"])
    # Leaves are pushed aside, not avoided at all costs: touching one is recorded, not a failure.
    rigid = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part not in SOFT_PARTS))
    leaves = SceneGeometry(tuple(p for p in plant.scene.primitives if p.part in SOFT_PARTS))
    rep = verify_trajectory(robot, traj, rigid, true_idx, cut_true, q_start=plan.q_start)
    leaf = verify_trajectory(robot, traj, leaves, true_idx, None) if leaves.primitives else None
    row["leaf_contact"] = bool(leaf is not None and "collision" in leaf.failures)
    row.update(
        duration_s=round(traj.duration, 4),
        path_length_rad=round(float(np.abs(np.diff(traj.q, axis=0)).sum()), 4),
        cut_error_mm=round(float(rep.cut_error) * 1e3, 3),
        min_distance_mm=round(float(rep.min_distance) * 1e3, 3),
    )
    failures = [f for f in rep.failures if f != "missed_cut"]
    if rep.cut_error > CUT_CAPTURE:
        failures.append("missed_cut")
    row["verify_failures"] = failures
    row["collisions"] = list(rep.collisions)
    if not failures:
        row["failure"] = "none"
    else:
        order = ("collision", "self_collision", "limits", "velocity", "acceleration", "missed_cut")
        first = next((f for f in order if f in failures), failures[0])
        row["failure"] = {"self_collision": "collision", "velocity": "limits", "acceleration": "limits"}.get(first, first)
    return row


# ---------------------------------------------------------------------------------------------
# the batch


def _row_path(out: Path, seed: int) -> Path:
    return out / "scenes" / f"{seed:06d}.json"


def load_rows(out: Path) -> dict[int, dict[str, Any]]:
    rows = {}
    for p in sorted((out / "scenes").glob("*.json")):
        try:
            row = json.loads(p.read_text())
            rows[int(row["seed"])] = row
        except (ValueError, KeyError, OSError):
            continue  # never half-written (atomic), but tolerate foreign files
    return rows


def _write_results(out: Path, rows: dict[int, dict[str, Any]], parquet: bool = False) -> None:
    lines = "".join(json.dumps(rows[s], sort_keys=True) + "\n" for s in sorted(rows))
    write_atomic(out / "results.jsonl", lines)
    if parquet:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            return
        flat = [{k: (json.dumps(v) if isinstance(v, (dict, list)) else v) for k, v in rows[s].items()} for s in sorted(rows)]
        tmp = out / ".results.parquet.tmp"
        pq.write_table(pa.Table.from_pylist(flat), tmp)
        tmp.replace(out / "results.parquet")


def _init_worker(robot: str) -> None:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from harvest.robot import load_robot

    load_robot(robot)  # heavy models once per worker, not once per scene


def simulate(opts: SimOptions) -> dict[str, Any]:
    """Run (or resume) a batch. Returns the summary (also written to OUT/summary.json)."""
    from tqdm import tqdm

    from harvest.robot import load_robot

    opts.validate()
    load_robot(opts.robot)  # fail fast on a bad robot name, with a clear error
    out = Path(opts.out)
    (out / "scenes").mkdir(parents=True, exist_ok=True)
    rows = load_rows(out)
    todo = [s for s in range(opts.seed, opts.seed + opts.scenes) if s not in rows]
    bar = tqdm(total=opts.scenes, initial=opts.scenes - len(todo), desc=f"simulate {opts.robot}", unit="scene")

    n_ok = sum(r.get("failure") == "none" for r in rows.values())
    last_write = time.monotonic()

    def done(row: dict[str, Any]) -> None:
        nonlocal n_ok, last_write
        write_json(_row_path(out, row["seed"]), row)  # the atomic source of truth, per scene
        rows[row["seed"]] = row
        n_ok += row.get("failure") == "none"
        bar.update(1)
        bar.set_postfix(ok=n_ok)
        # results.jsonl is derived from the scene files: rebuilding it per scene would make a
        # long batch quadratic in I/O, so refresh it every RESULTS_EVERY_S seconds
        if time.monotonic() - last_write > RESULTS_EVERY_S:
            _write_results(out, rows)
            last_write = time.monotonic()

    if opts.backend == "ray":
        from harvest.sim_ray import run_ray

        run_ray(todo, opts, done)
    elif opts.workers == 1:
        for s in todo:
            done(run_scene(s, opts.robot, opts.use_labels, opts.method))
    else:
        _run_pool(todo, opts, done)
    bar.close()
    seeds = range(opts.seed, opts.seed + opts.scenes)
    batch = {s: rows[s] for s in seeds if s in rows}
    _write_results(out, rows, opts.parquet)
    from harvest.sim_report import summarise

    return summarise(batch, out)


def _run_pool(todo: list[int], opts: SimOptions, done) -> None:
    """Process pool that survives a worker dying (kill -9). The scenes in flight when the pool
    broke are suspects: each is rerun alone in a fresh worker, and one that dies again is recorded
    as an error row. The others carry on."""
    queue = list(todo)
    while queue:
        suspects = _pool_pass(queue, opts, done)
        for s in suspects:
            if _pool_pass([s], replace(opts, workers=1), done):
                done(_dead_row(s, opts.robot))


def _pool_pass(queue: list[int], opts: SimOptions, done) -> list[int]:
    """Run scenes from ``queue`` (consumed) until done or the pool breaks; returns the suspects."""
    with ProcessPoolExecutor(opts.workers, initializer=_init_worker, initargs=(opts.robot,)) as pool:
        futs: dict[Future, int] = {}
        while queue or futs:
            while queue and len(futs) < 2 * opts.workers:
                s = queue.pop(0)
                futs[pool.submit(run_scene, s, opts.robot, opts.use_labels, opts.method)] = s
            finished, _ = wait(futs, return_when=FIRST_COMPLETED)
            broken = False
            for f in finished:
                try:
                    row = f.result()
                except BrokenProcessPool:
                    broken = True
                    continue
                futs.pop(f)
                done(row)
            if broken:
                pool.shutdown(wait=False, cancel_futures=True)
                return sorted(futs.values())
    return []


def _dead_row(seed: int, robot: str) -> dict[str, Any]:
    return {
        "seed": seed,
        "robot": robot,
        "status": "error",
        "failure": "error",
        "reason": "worker process died (twice) while running this scene",
    }
