"""Speed of a pick now against a baseline revision, measured side by side in one run (issues 16, 28).

    python benchmarks/bench_speed.py --frames data/heldout [--baseline 5272d07] [--n 30] \\
        [--motion-scenes 40] [--robots ur5 panda] [--cold 10] [--sim-scenes 20]

The baseline is checked out into a temporary git worktree and imported from there (same venv;
both revisions' kernels built ahead of time where they have ``harvest/kernels.py``, else jitted);
both revisions time the same frame folders (read from disk, so generator changes do not
matter) in alternating worker processes (baseline, now, now, baseline over two halves of the
frames, so machine drift hits both). Prints median and p95 per measure, the goal beside:
- from frames, successful picks: frame -> verified trajectory (goal <= 50 ms median, <= 120 p95);
- from frames, answers that plan a look first (look, then cut) and failing frames (goal <= 60 ms median);
- from labels, successful picks (perfect keypoints: scene, cut pose, IK, plan, time, validate);
- planning alone on the motion benchmark's scenes, successful (goal <= 25 ms median);
- the first ``plan_pick`` in a fresh process (goal <= 300 ms) and the warm stage medians
  (goals: detect <= 25 ms, IK <= 5 ms, validate <= 8 ms);
- the cold command line: ``harvest plan FRAME`` as a whole process, wall clock (goal <= 0.8 s);
- ``harvest simulate`` scenes per second with rendering on 2 workers (goal >= 4).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("_speed_worker.py")
GOALS = {"frames ok": "<= 50 / <= 120", "frames look": "", "frames failing": "<= 60 median", "labels ok": "", "motion ok": "<= 25 median",
         "first plan_pick": "<= 300", "import + load_robot": ""}
STAGE_GOALS = {"detect": "<= 25", "ik": "<= 5", "validate": "<= 8"}


def _run(src: Path, robot: str, frames: Path, n: int, motion: tuple[int, int], out: Path) -> list[dict]:
    env = dict(os.environ, PYTHONPATH=str(src))
    subprocess.run([sys.executable, str(WORKER), robot, str(frames), str(n), str(motion[0]), str(motion[1]), str(out)],
                   env=env, check=True, cwd=tempfile.gettempdir())
    return [json.loads(line) for line in out.read_text().splitlines()]


def _subset(frames: Path, names: list[str], dst: Path) -> Path:
    dst.mkdir(parents=True, exist_ok=True)
    for name in names:
        link = dst / name
        if not link.exists():
            link.symlink_to((frames / name).resolve())
    return dst


def _stats(rows: list[dict], kind: str, ok: bool | str) -> str:
    """Wall ms of ``kind`` rows: ``ok`` True (status ok), False (failing: neither ok nor a
    look) or a status name."""
    def pick(status: str) -> bool:
        return status == ok if isinstance(ok, str) else (status == "ok") == ok and (ok or status != "look")
    w = [r["wall_ms"] for r in rows if r["kind"] == kind and pick(r["status"])]
    if not w:
        return "n/a (0)"
    return f"{np.median(w):.0f} / {np.percentile(w, 95):.0f} ({len(w)})"


def _stage_table(rows: dict[str, list[dict]], kind: str) -> None:
    """Warm stage medians over every ``kind`` pick (ok and failing), baseline beside now."""
    names = sorted({k for label in rows for r in rows[label] if r["kind"] == kind for k in r["timings_ms"]})
    print(f"| stage ({kind}, warm) | baseline median / p95 | now median / p95 | goal |\n|---|---|---|---|")
    for name in names:
        cells = []
        for label in ("baseline", "now"):
            v = [r["timings_ms"][name] for r in rows[label] if r["kind"] == kind and name in r["timings_ms"]]
            cells.append(f"{np.median(v):.1f} / {np.percentile(v, 95):.1f}" if v else "n/a")
        print(f"| {name} | {cells[0]} | {cells[1]} | {STAGE_GOALS.get(name, '')} |")


def _cold(src: Path, robot: str, frame: Path, out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(src))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "harvest.cli", "plan", str(frame), "--robot", robot, "--out", str(out)],
                   env=env, cwd=tempfile.gettempdir(), capture_output=True, check=False)
    return 1e3 * (time.perf_counter() - t0)


def _sim_rate(src: Path, robot: str, scenes: int, out: Path) -> float:
    env = dict(os.environ, PYTHONPATH=str(src))
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "harvest.cli", "simulate", "--scenes", str(scenes), "--seed", "200000",
                    "--split", "heldout", "--workers", "2", "--robot", robot, "--out", str(out)],
                   env=env, cwd=tempfile.gettempdir(), capture_output=True, check=True)
    return scenes / (time.perf_counter() - t0)


def _pct(v: list[float]) -> str:
    return f"{np.median(v):.0f} / {np.percentile(v, 95):.0f} ({len(v)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, required=True, help="frame folders (harvest render output)")
    ap.add_argument("--baseline", default="5272d07", help="git revision to compare against")
    ap.add_argument("--n", type=int, default=30, help="frames per robot")
    ap.add_argument("--motion-scenes", type=int, default=40)
    ap.add_argument("--robots", nargs="+", default=["ur5", "panda"])
    ap.add_argument("--cold", type=int, default=10, help="whole `harvest plan` processes per revision (0: skip)")
    ap.add_argument("--sim-scenes", type=int, default=20, help="scenes of `harvest simulate` per revision (0: skip)")
    a = ap.parse_args()
    frames = a.frames.resolve()
    names = sorted(p.name for p in frames.iterdir() if p.is_dir())[: a.n]
    halves = [names[: len(names) // 2], names[len(names) // 2 :]]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = tmp / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), a.baseline], check=True,
                       capture_output=True)
        try:
            for src in (base, ROOT):
                if (src / "harvest" / "kernels.py").exists():  # the ahead-of-time kernels, as an install has them
                    subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=src, check=True,
                                   capture_output=True)
                # numba caches jitted kernels per source path: compile both before timing
                subprocess.run([sys.executable, "-c", "from harvest.perception.geometric import compile_kernels; "
                                "compile_kernels()"], env=dict(os.environ, PYTHONPATH=str(src)), check=True,
                               cwd=tempfile.gettempdir(), capture_output=True)
            print(f"baseline {a.baseline} vs the working tree; {len(names)} frames of {frames}, "
                  f"{a.motion_scenes} motion scenes; load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
            for robot in a.robots:
                rows: dict[str, list[dict]] = {"baseline": [], "now": []}
                order = [("baseline", base, 0), ("now", ROOT, 0), ("now", ROOT, 1), ("baseline", base, 1)]
                for i, (label, src, h) in enumerate(order):
                    sub = _subset(frames, halves[h], tmp / f"half{h}")
                    m0 = a.motion_scenes // 2
                    motion = (0, m0) if h == 0 else (m0, a.motion_scenes - m0)
                    rows[label] += _run(src, robot, sub, len(halves[h]), motion, tmp / f"{robot}_{i}.jsonl")
                print(f"\n{robot}: wall ms, median / p95 (n)")
                print("| measure | baseline | now | goal |\n|---|---|---|---|")
                for kind, ok, name in (("frames", True, "frames ok"), ("frames", "look", "frames look"),
                                       ("frames", False, "frames failing"), ("labels", True, "labels ok"),
                                       ("motion", True, "motion ok")):
                    print(f"| {name} | {_stats(rows['baseline'], kind, ok)} | {_stats(rows['now'], kind, ok)} | {GOALS[name]} |")
                for kind, name in (("first", "first plan_pick"), ("startup", "import + load_robot")):
                    cells = [_pct([r["wall_ms"] for r in rows[label] if r["kind"] == kind]) for label in ("baseline", "now")]
                    print(f"| {name} | {cells[0]} | {cells[1]} | {GOALS[name]} |")
                for kind in ("frames", "labels"):  # frame picks mostly answer a look: labels reach IK and validation
                    print()
                    _stage_table(rows, kind)
                if a.cold:
                    frame = frames / names[0]
                    cold: dict[str, list[float]] = {"baseline": [], "now": []}
                    for i in range(a.cold):  # alternate, so drift hits both
                        for label, src in (("baseline", base), ("now", ROOT))[:: 1 if i % 2 == 0 else -1]:
                            cold[label].append(_cold(src, robot, frame, tmp / "cold_plan.json"))
                    print(f"\n| cold `harvest plan {frame.name} --robot {robot}` (whole process, ms) | baseline | now | goal |")
                    print(f"|---|---|---|---|\n| median / p95 (n) | {_pct(cold['baseline'])} | {_pct(cold['now'])} | <= 800 |")
                if a.sim_scenes:
                    rates = {label: _sim_rate(src, robot, a.sim_scenes, tmp / f"sim_{label}_{robot}")
                             for label, src in (("baseline", base), ("now", ROOT))}
                    print(f"\n| `harvest simulate --scenes {a.sim_scenes} --workers 2` (look, then cut; rendering) | baseline | now | goal |")
                    print(f"|---|---|---|---|\n| scenes / s | {rates['baseline']:.2f} | {rates['now']:.2f} | >= 4 |")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False,
                           capture_output=True)


if __name__ == "__main__":
    main()
