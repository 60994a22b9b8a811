"""Speed of a pick now against a baseline revision, measured side by side in one run (issue 16).

    python benchmarks/bench_speed.py --frames data/heldout [--baseline efacbc6] [--n 30] \\
        [--motion-scenes 40] [--robots ur5 panda]

The baseline is checked out into a temporary git worktree and imported from there (same venv);
both revisions time the same frame folders (read from disk, so generator changes do not
matter) in alternating worker processes (baseline, now, now, baseline over two halves of the
frames, so machine drift hits both). Prints median and p95 per measure, the goal beside:
- from frames, successful picks: frame -> verified trajectory (goal <= 50 ms median, <= 150 p95);
- from frames, failing frames (goal <= 200 ms median);
- from labels, successful picks (perfect keypoints: scene, cut pose, IK, plan, time, validate);
- planning alone on the motion benchmark's scenes, successful (goal <= 25 ms median).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
WORKER = Path(__file__).with_name("_speed_worker.py")
GOALS = {"frames ok": "<= 50 / <= 150", "frames failing": "<= 200 median", "labels ok": "", "motion ok": "<= 25 median"}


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


def _stats(rows: list[dict], kind: str, ok: bool) -> str:
    w = [r["wall_ms"] for r in rows if r["kind"] == kind and (r["status"] == "ok") == ok]
    if not w:
        return "n/a (0)"
    return f"{np.median(w):.0f} / {np.percentile(w, 95):.0f} ({len(w)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=Path, required=True, help="frame folders (harvest render output)")
    ap.add_argument("--baseline", default="efacbc6", help="git revision to compare against")
    ap.add_argument("--n", type=int, default=30, help="frames per robot")
    ap.add_argument("--motion-scenes", type=int, default=40)
    ap.add_argument("--robots", nargs="+", default=["ur5", "panda"])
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
                for kind, ok, name in (("frames", True, "frames ok"), ("frames", False, "frames failing"),
                                       ("labels", True, "labels ok"), ("motion", True, "motion ok")):
                    print(f"| {name} | {_stats(rows['baseline'], kind, ok)} | {_stats(rows['now'], kind, ok)} | {GOALS[name]} |")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)], check=False,
                           capture_output=True)


if __name__ == "__main__":
    main()
