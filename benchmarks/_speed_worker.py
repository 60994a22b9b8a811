"""Worker of bench_speed.py: times picks with whichever ``harvest`` is first on sys.path.

    python benchmarks/_speed_worker.py ROBOT FRAMES_DIR N_FRAMES MOTION_FIRST MOTION_COUNT OUT.jsonl

Times the imports with ``load_robot`` and the process's first pick (robot, collision model,
ONNX session, kernels loaded; it is also the warm-up), then per frame: plan_pick from
the frame and from its labels; then plan_motion on motion-benchmark scenes MOTION_FIRST ..
MOTION_FIRST + MOTION_COUNT - 1 (planning alone). One JSON line per call: kind, wall ms, status, stage timings.
"""

from __future__ import annotations

import json
import sys
import time
import warnings
from pathlib import Path


def main() -> None:
    robot_name, frames_dir, n_frames = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    first, count, out = int(sys.argv[4]), int(sys.argv[5]), Path(sys.argv[6])
    warnings.simplefilter("ignore")
    t_start = time.perf_counter()
    import harvest
    from harvest.io.frame import read_frame
    from harvest.motion.motion import load_motion_config, plan_motion
    from harvest.motion.motion_scenes import motion_scene

    robot = harvest.load_robot(robot_name)
    startup_ms = 1e3 * (time.perf_counter() - t_start)
    folders = sorted(p for p in frames_dir.iterdir() if p.is_dir())[:n_frames]
    frames = [read_frame(p) for p in folders]
    t0 = time.perf_counter()
    first_plan = harvest.plan_pick(frames[0], robot)  # the first pick of a process (also the warm-up)
    rows = [{"kind": "startup", "frame": "", "wall_ms": startup_ms, "status": "", "timings_ms": {}},
            {"kind": "first", "frame": folders[0].name, "wall_ms": 1e3 * (time.perf_counter() - t0),
             "status": first_plan.status.value, "timings_ms": dict(first_plan.timings_ms)}]
    for p, f in zip(folders, frames):
        for labels in (False, True):
            t0 = time.perf_counter()
            plan = harvest.plan_pick(f, robot, use_labels=labels)
            rows.append({"kind": "labels" if labels else "frames", "frame": p.name, "wall_ms": 1e3 * (time.perf_counter() - t0),
                         "status": plan.status.value, "timings_ms": dict(plan.timings_ms)})
    cfg = load_motion_config()
    for seed in range(first, first + count):
        ms = motion_scene(seed)
        target = ms.targets[seed % len(ms.targets)]
        obstacles = ms.obstacles()
        t0 = time.perf_counter()
        res = plan_motion(robot, ms.skeletons, target, robot.q_home, cfg, obstacles=obstacles)
        rows.append({"kind": "motion", "frame": seed, "wall_ms": 1e3 * (time.perf_counter() - t0),
                     "status": res.status.value, "timings_ms": dict(res.timings_ms)})
    out.write_text("".join(json.dumps(r) + "\n" for r in rows))


if __name__ == "__main__":
    main()
