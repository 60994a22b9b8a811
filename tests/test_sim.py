"""Offline simulation batches: rows, resume, determinism, and faults (a raising scene, kill -9)."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest

import harvest.sim.scene as sim_scene
from harvest.sim.batch import SimOptions, load_rows, simulate

SEEDS = 3


def _strip(rows):
    return {s: {k: v for k, v in r.items() if k != "timings_ms"} for s, r in rows.items()}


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
        if r["failure"] == "none":
            assert r["cut_error_mm"] <= 5.0 and r["verify_failures"] == []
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
    os.kill(workers[-1].pid, signal.SIGKILL)
    assert proc.wait(timeout=400) == 0
    rows = load_rows(out)
    assert sorted(rows) == [70, 71, 72, 73]  # the batch went on; the killed scene was rerun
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
