"""Offline simulation batches: rows, resume, determinism, and faults (a raising scene, kill -9,
a scene that kills its worker once or twice)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import harvest.sim.scene as sim_scene
from harvest.sim.batch import SimOptions, load_rows, simulate

SEEDS = 3
MIN_OK = 1
"""Successful (verified, cut) scenes required of the SEEDS labelled scenes of the batch fixture."""


RUN_METADATA = ("timings_ms", "worker")
"""Row fields that say how a scene ran, not what it gave: left out when rows are compared."""


def _strip(rows):
    return {s: {k: v for k, v in r.items() if k not in RUN_METADATA} for s, r in rows.items()}


def _die_in_worker(monkeypatch, marks, times):
    """Make the scenes in ``times`` (seed -> n) SIGKILL their pool worker on their first n runs.

    Each death leaves ``marks/<seed>.<pid>``. The pool forks, so the patched ``_run_scene`` is
    what the workers run; in the test process itself (workers=1) nothing is killed."""
    real = sim_scene._run_scene
    parent = os.getpid()

    def fake(seed, *a):
        if os.getpid() != parent and len(list(marks.glob(f"{seed}.*"))) < times.get(seed, 0):
            (marks / f"{seed}.{os.getpid()}").write_text("")
            os.kill(os.getpid(), signal.SIGKILL)
        return real(seed, *a)

    monkeypatch.setattr(sim_scene, "_run_scene", fake)


def _deaths(marks, seed):
    return sorted(int(p.suffix[1:]) for p in marks.glob(f"{seed}.*"))


@pytest.fixture(scope="module")
def batch(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    summary = simulate(SimOptions(SEEDS, 50, "ur5", out, workers=1, use_labels=True))
    return out, summary


def test_rows_summary_and_plots(batch):
    out, summary = batch
    rows = load_rows(out)
    assert sorted(rows) == list(range(50, 50 + SEEDS))
    lines = (out / "results.jsonl").read_text().splitlines()
    assert [json.loads(x)["seed"] for x in lines] == sorted(rows)
    for r in rows.values():
        assert r["failure"] in ("none", *sim_scene.FAILURES)
        assert r["failure"] != "error", r["reason"]
        assert "total" in r["timings_ms"]
        assert r["worker"] == {"pid": os.getpid(), "attempt": 1}  # workers=1 runs in this process
        if r["failure"] == "none":
            assert r["cut_error_mm"] <= 5.0 and r["verify_failures"] == []
    # from labels the planner cuts about half the bunches: these seeds must give some cuts
    ok = [s for s, r in rows.items() if r["failure"] == "none"]
    assert len(ok) >= MIN_OK, {s: (r["failure"], r["reason"]) for s, r in rows.items()}
    assert summary["failures"]["none"] == len(ok)
    assert summary["scenes"] == SEEDS and sum(summary["failures"].values()) == SEEDS
    assert (out / "summary.png").stat().st_size > 1000 and (out / "summary.md").exists()


def test_rerun_skips_done_scenes_and_same_seed_same_rows(batch, tmp_path):
    out, _ = batch
    before = {p.name: p.stat().st_mtime_ns for p in (out / "scenes").iterdir()}
    simulate(SimOptions(SEEDS, 50, "ur5", out, workers=1, use_labels=True))
    assert {p.name: p.stat().st_mtime_ns for p in (out / "scenes").iterdir()} == before
    # a fresh run of one of the seeds reproduces its row exactly (timings aside)
    fresh = simulate(SimOptions(1, 51, "ur5", tmp_path, workers=1, use_labels=True))
    assert fresh["scenes"] == 1
    assert _strip(load_rows(tmp_path))[51] == _strip(load_rows(out))[51]


def test_raising_scene_is_an_error_row(tmp_path, monkeypatch):
    real = sim_scene._run_scene

    def flaky(seed, *a):
        if seed == 61:
            raise RuntimeError("boom")
        return real(seed, *a)

    monkeypatch.setattr(sim_scene, "_run_scene", flaky)
    simulate(SimOptions(2, 60, "ur5", tmp_path, workers=1, use_labels=True))
    rows = load_rows(tmp_path)
    assert rows[61]["failure"] == "error" and "boom" in rows[61]["reason"]
    assert rows[60]["failure"] != "error"


def test_worker_killed_mid_scene_reruns_the_scenes_in_flight_alone(tmp_path, monkeypatch):
    """Seed 90 kills its worker (kill -9 of itself) the first time it runs: the scenes in flight
    then are rerun alone, each in a fresh worker (attempt 2, a new pid each), to real results."""
    marks = tmp_path / "marks"
    marks.mkdir()
    _die_in_worker(monkeypatch, marks, {90: 1})
    simulate(SimOptions(2, 90, "ur5", tmp_path / "run", workers=2, use_labels=True))
    rows = load_rows(tmp_path / "run")
    assert sorted(rows) == [90, 91]
    (dead,) = _deaths(marks, 90)
    assert all(r["failure"] != "error" for r in rows.values()), {s: r["reason"] for s, r in rows.items()}
    # the scene that was running on the killed worker ran again, in another process
    assert rows[90]["worker"]["attempt"] == 2
    assert rows[90]["worker"]["pid"] not in (dead, os.getpid())
    # each rerun had a fresh worker of its own: no pid shared with another row or the dead worker
    reruns = [r["worker"]["pid"] for r in rows.values() if r["worker"]["attempt"] == 2]
    firsts = {r["worker"]["pid"] for r in rows.values() if r["worker"]["attempt"] == 1}
    assert len(set(reruns)) == len(reruns) and not set(reruns) & (firsts | {dead})
    # a rerun gives the row an undisturbed run gives
    fresh = simulate(SimOptions(1, 90, "ur5", tmp_path / "fresh", workers=1, use_labels=True))
    assert fresh["scenes"] == 1
    assert _strip(load_rows(tmp_path / "fresh"))[90] == _strip(rows)[90]


def test_scene_that_kills_its_worker_twice_is_an_error_row(tmp_path, monkeypatch):
    marks = tmp_path / "marks"
    marks.mkdir()
    _die_in_worker(monkeypatch, marks, {92: 99})
    summary = simulate(SimOptions(1, 92, "ur5", tmp_path / "run", workers=2, use_labels=True))
    rows = load_rows(tmp_path / "run")
    deaths = _deaths(marks, 92)
    assert len(deaths) == 2 and len(set(deaths)) == 2  # once in the pool, once alone; then no third try
    r = rows[92]
    assert r["failure"] == "error" and r["status"] == "error" and r["robot"] == "ur5"
    assert r["reason"] == "worker process died (twice) while running this scene"
    assert r["worker"] == {"pid": None, "attempt": 2}
    assert summary["failures"]["error"] == 1
    (line,) = (tmp_path / "run" / "results.jsonl").read_text().splitlines()
    assert json.loads(line)["failure"] == "error"


def _children(pid):
    import psutil

    try:
        return [c for c in psutil.Process(pid).children(recursive=True) if c.is_running()]
    except psutil.NoSuchProcess:
        return []


@pytest.mark.slow
def test_worker_kill9_and_killed_run_resume(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "harvest.cli", "simulate", "--scenes", "4", "--seed", "70", "--robot", "ur5",
           "--workers", "2", "--out", str(out), "--use-labels"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # kill -9 one worker once the pool is up
    deadline = time.time() + 120
    while time.time() < deadline and len(_children(proc.pid)) < 2:
        time.sleep(0.2)
    time.sleep(1.0)
    workers = [c for c in _children(proc.pid) if c.cmdline() and "python" in c.cmdline()[0]]
    assert workers, "pool never started"
    first_pool = {c.pid for c in workers}
    killed = workers[-1].pid
    os.kill(killed, signal.SIGKILL)
    assert proc.wait(timeout=400) == 0
    rows = load_rows(out)
    assert sorted(rows) == [70, 71, 72, 73]  # the batch went on
    assert all(r["failure"] != "error" for r in rows.values()), {s: r["reason"] for s, r in rows.items()}
    assert any(r["failure"] == "none" for r in rows.values())
    # the scenes in flight when the worker died were rerun (attempt 2), each alone in a fresh
    # worker: none finished in the killed process, and no rerun shares a process
    pids = {s: r["worker"]["pid"] for s, r in rows.items()}
    assert killed not in pids.values()
    reruns = [pids[s] for s, r in rows.items() if r["worker"]["attempt"] == 2]
    assert reruns, "no scene was rerun after the kill"
    assert len(set(reruns)) == len(reruns) and not set(reruns) & first_pool
    # now kill the whole run mid-way and resume: identical rows to the uninterrupted run
    out2 = tmp_path / "resumed"
    proc = subprocess.Popen([*cmd[:-2], str(out2), "--use-labels"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    while not list((out2 / "scenes").glob("*.json")) and proc.poll() is None:
        time.sleep(0.2)
    for c in _children(proc.pid):
        c.kill()
    proc.kill()
    proc.wait()
    partial = len(list((out2 / "scenes").glob("*.json")))
    assert partial < 4
    for p in (out2 / "scenes").glob("*.json"):
        json.loads(p.read_text())  # atomic: never half-written
    assert subprocess.run([*cmd[:-2], str(out2), "--use-labels"], capture_output=True).returncode == 0
    assert _strip(load_rows(out2)) == _strip(rows)


def test_a_plan_aimed_at_no_true_bunch_is_still_checked_against_the_plant(monkeypatch):
    """A wrong-target plan is executed all the same: its trajectory is verified against the rigid
    ground truth, and a contact makes the scene a collision, not just a wrong target."""
    import dataclasses

    import harvest.motion.verify as verify_mod
    import harvest.pick.pipeline as pipeline

    real = pipeline.plan_pick

    def aimed_off(frame, robot, q_start=None, cfg=None, use_labels=False, **_kw):
        plan = real(frame, robot, q_start, cfg, use_labels=True)
        if plan.target is None:
            return plan
        det = plan.detections[plan.target]
        moved = dataclasses.replace(det, kpts3d={**det.kpts3d, "P3": np.asarray(det.kpts3d["P3"]) + [0.0, 0.3, 0.0]})
        dets = tuple(moved if i == plan.target else d for i, d in enumerate(plan.detections))
        return dataclasses.replace(plan, detections=dets)

    monkeypatch.setattr(pipeline, "plan_pick", aimed_off)
    row = sim_scene.run_scene(200037, "ur5", split="heldout")
    assert row["status"] == "ok", row["reason"]  # a real, verified plan ...
    assert row["true_target"] is None and row["wrong_target"] is True  # ... at no true bunch
    assert row["failure"] in ("wrong_target", "collision") and "collisions" in row
    calls = []
    real_verify = verify_mod.verify_trajectory

    def touching(robot, traj, scene, target, cut, *a, **k):
        calls.append(target)
        rep = real_verify(robot, traj, scene, target, cut, *a, **k)
        return dataclasses.replace(rep, ok=False, failures=("collision",), collisions=("cutter|plant0/stem@0.5s",))

    monkeypatch.setattr(verify_mod, "verify_trajectory", touching)
    row = sim_scene.run_scene(200037, "ur5", split="heldout")
    assert row["failure"] == "collision" and row["collisions"] == ["cutter|plant0/stem@0.5s"]
    assert calls and calls[0] < 0  # checked with no bunch's peduncle allowed


def test_rail_follows_each_out_of_reach_answer(monkeypatch):
    """--rail moves the platform by every shift a pick asks for, re-rendering and re-picking
    each time, and stops after RAIL_MOVES moves; the row says where the platform went."""
    import harvest.scene.dataset as dataset
    import harvest.scene.plant as plant_mod
    import harvest.scene.render as render

    answers = []
    shifts = []
    monkeypatch.setattr(dataset, "scene_camera", lambda seed, split: ("plant", None, None, None))
    monkeypatch.setattr(render, "render_frame", lambda *a: type("R", (), {"frame": None})())
    monkeypatch.setattr(plant_mod, "shift_plant", lambda plant, d: shifts.append(d) or plant)

    def pick(seed, robot, cfg, use_labels, plant, frame, render_ms, look_seed, picked=()):
        return dict(answers.pop(0)), None

    monkeypatch.setattr(sim_scene, "_pick", pick)
    far = {"status": "out_of_reach", "rail_shift": 0.1, "failure": "ik", "reason": "far"}
    answers[:] = [far, {**far, "rail_shift": -0.05}, {"status": "ok", "failure": "none"}]
    row = sim_scene._run_scene(1, "ur5", True, None, rail=True)
    assert row["status"] == "ok" and row["rail_moves"] == [0.1, -0.05] and row["rail_moved"] == 0.05
    assert row["fixed_base"]["reason"] == "far" and len(shifts) == 2
    np.testing.assert_allclose(shifts[0], [0.0, -0.1, 0.0])  # the plant moves by minus the shift
    # a pick that always asks for more stops after RAIL_MOVES moves
    answers[:] = [far] * (sim_scene.RAIL_MOVES + 1)
    row = sim_scene._run_scene(1, "ur5", True, None, rail=True)
    assert len(row["rail_moves"]) == sim_scene.RAIL_MOVES and row["status"] == "out_of_reach" and not answers
    # without --rail the first answer stands
    answers[:] = [far]
    assert "rail_moved" not in sim_scene._run_scene(1, "ur5", True, None, rail=False)
