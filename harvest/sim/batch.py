"""Offline pick simulations: generate a plant, render it, plan from the frame exactly as
`harvest plan` does, and verify against the exact ground truth.

Each scene's row is written atomically to ``OUT/scenes/<seed>.json`` the moment it finishes, so a
killed run loses nothing and a rerun skips what is done; ``OUT/results.jsonl`` is rebuilt from
those rows (atomically) as the batch goes.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from harvest.errors import HarvestError
from harvest.io.frame import write_atomic, write_json
from harvest.sim.scene import error_row, run_cycle, run_scene

RESULTS_EVERY_S = 10.0
"""How often results.jsonl is rebuilt from the per-scene rows during a batch [s]."""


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
    split: str = "all"
    """Generator split of the scenes (harvest.scene.split): all, train or heldout."""
    looks: int = 2
    """At most this many wrist-camera looks per pick (look, then cut); 0: plan from the far frame alone."""
    cycle: bool = False
    """A harvest cycle per plant: every ripe truss in turn (harvest.sim.scene.run_cycle)."""
    look: str = "auto"
    """When to look: auto (the cut zone is unsure) or always (at least once), as ``harvest plan --look``."""
    rail: bool = False
    """A pick out of reach moves the platform along the rail by the plan's ``rail_shift`` and picks again
    (up to ``sim.scene.RAIL_MOVES`` moves)."""

    def validate(self) -> None:
        if self.scenes < 1:
            raise HarvestError(f"must be >= 1, got {self.scenes}", field="--scenes")
        if self.workers < 1:
            raise HarvestError(f"must be >= 1, got {self.workers}", field="--workers")
        if self.cycle and self.backend != "local":
            raise HarvestError("a harvest cycle runs on the local backend", field="--cycle")
        if self.look not in ("auto", "always"):
            raise HarvestError(f"'{self.look}' is not valid (valid: auto, always; --looks 0 never looks)", field="--look")
        if not 0 <= self.looks <= 4:
            raise HarvestError(f"must be 0..4, got {self.looks}", field="--looks")
        if self.split not in ("all", "train", "heldout"):
            raise HarvestError(f"'{self.split}' is not valid (valid: all, train, heldout)", field="--split")
        if self.backend not in ("local", "ray"):
            raise HarvestError(f"'{self.backend}' is not valid (valid: local, ray)", field="--backend")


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


def _one(seed: int, opts: SimOptions, attempt: int) -> dict[str, Any]:
    """The row of one scene: a pick, or a harvest cycle with ``opts.cycle``."""
    if opts.cycle:
        row = run_cycle(seed, opts.robot, opts.use_labels, opts.method, opts.split, opts.looks, opts.look)
        import os

        row["worker"] = {"pid": os.getpid(), "attempt": attempt}
        return row
    return run_scene(seed, opts.robot, opts.use_labels, opts.method, opts.split, opts.looks, attempt, opts.look,
                     opts.rail)


def _init_worker(robot: str) -> None:
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from harvest.motion.robot import load_robot

    load_robot(robot)  # heavy models once per worker, not once per scene


def simulate(opts: SimOptions) -> dict[str, Any]:
    """Run (or resume) a batch. Returns the summary (also written to OUT/summary.json)."""
    from tqdm import tqdm

    from harvest.motion.robot import load_robot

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
        from harvest.sim.ray_backend import run_ray

        run_ray(todo, opts, done)
    elif opts.workers == 1:
        for s in todo:
            done(_one(s, opts, 1))
    else:
        _run_pool(todo, opts, done)
    bar.close()
    seeds = range(opts.seed, opts.seed + opts.scenes)
    batch = {s: rows[s] for s in seeds if s in rows}
    _write_results(out, rows, opts.parquet)
    from harvest.sim.report import summarise

    return summarise(batch, out)


def _run_pool(todo: list[int], opts: SimOptions, done) -> None:
    """Process pool that survives a worker dying (kill -9). The scenes in flight when the pool
    broke are suspects: each is rerun alone in a fresh worker, and one that dies again is recorded
    as an error row. The others carry on."""
    queue = list(todo)
    while queue:
        suspects = _pool_pass(queue, opts, done)
        for s in suspects:
            if _pool_pass([s], replace(opts, workers=1), done, attempt=2):
                row = error_row(s, opts.robot, "worker process died (twice) while running this scene")
                done({**row, "worker": {"pid": None, "attempt": 2}})


def _pool_pass(queue: list[int], opts: SimOptions, done, attempt: int = 1) -> list[int]:
    """Run scenes from ``queue`` (consumed) until done or the pool breaks; returns the suspects.
    ``attempt`` is recorded in each row's ``worker`` (2: a suspect rerun alone)."""
    with ProcessPoolExecutor(opts.workers, initializer=_init_worker, initargs=(opts.robot,)) as pool:
        futs: dict[Future, int] = {}
        while queue or futs:
            while queue and len(futs) < 2 * opts.workers:
                s = queue.pop(0)
                futs[pool.submit(_one, s, opts, attempt)] = s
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
