"""The `harvest` command line. A leaf: nothing imports it.

Exit codes: 0 = done (a plan was made); 1 = no plan / nothing found, with the reason on one
line; 2 = invalid input (the message names the file and field); 3 = look first (``harvest plan``:
plan.json holds the move to the look pose and a ``look`` object; capture a frame there and plan
again with it); 4 = internal error (set HARVEST_DEBUG=1 to see its traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings
from pathlib import Path
from typing import NoReturn

EXIT_OK, EXIT_NO_PLAN, EXIT_INVALID, EXIT_LOOK, EXIT_INTERNAL = 0, 1, 2, 3, 4
VALUE_OPTIONS = ("--q-start", "--q")
"""Options whose value may start with '-' (joint angles): ``--q-start -0.1,...`` is joined into
``--q-start=-0.1,...`` before argparse, which would take the value for an option."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # argparse's own exit code 2 matches EXIT_INVALID
        self.exit(EXIT_INVALID, f"harvest: error: {message}\n")


def _sub(subs, name: str, help: str, example: str) -> argparse.ArgumentParser:
    return subs.add_parser(
        name,
        help=help,
        description=f"{help}\n\nexample:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="harvest", description="RGB-D frame of a tomato plant -> collision-free cutting trajectory.")
    subs = p.add_subparsers(dest="cmd", required=True, parser_class=_Parser)

    s = _sub(subs, "render", "Render synthetic frame folders with ground truth.", "harvest render --seed 0 --count 100 --out data/train --preview")
    s.add_argument("--seed", type=int, default=0, help="first seed; frame i uses seed+i")
    s.add_argument("--count", type=int, default=1)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--preview", action="store_true", help="also write a PNG mosaic per frame")
    s.add_argument("--split", choices=("all", "train", "heldout", "style"), default="all",
                   help="parameter regions: all (full ranges), train (never the held-out regions), heldout; "
                        "style: train's ranges in the held-out shading modes")
    s.add_argument("--view", choices=("far", "close", "mix"), default="far",
                   help="far: the working distance (default); close: a wrist camera's look at the cut zone, "
                        "12-35 cm (render.yaml close_*); mix: close with the training share (0.35)")
    s.add_argument("--style-share", type=float, default=None,
                   help="share of frames in a random appearance style (render.yaml style_share, default 0)")
    s.add_argument("--look", type=Path, default=None,
                   help="plan.json of a 'look' answer: render the wrist camera's frame of scene --seed at its "
                        "look.q (forward kinematics @ look.T_flange_camera) -> OUT/frame_<seed>_look<index>")

    s = _sub(subs, "detect", "Detect tomato bunches and their 11 keypoints in a frame folder.", "harvest detect data/frame_000007 --out detections.json --preview")
    s.add_argument("frame_dir", type=Path)
    s.add_argument("--method", choices=("auto", "tpmv2", "geometric"), default="auto")
    s.add_argument("--out", type=Path, default=None, help="detections.json (default: print to stdout)")
    s.add_argument("--preview", action="store_true", help="write <out>.png with boxes and skeletons")
    s.add_argument("--model", type=Path, default=None, help="TPMv2 RPN .onnx (default: the shipped model)")

    s = _sub(subs, "plan", "Plan a collision-free cut of the best bunch in a frame (or several frames of one plant).",
             "harvest plan data/frame_000007 --robot ur5 --out plan.json")
    s.add_argument("frame_dir", type=Path, nargs="+",
                   help="one or more frame folders of the same plant (detections are fused, clouds joined)")
    s.add_argument("--robot", default="ur5", help="ur5 | panda | path to a robot YAML")
    s.add_argument("--q-start", default=None,
                   help="comma-separated joint angles [rad] (default: home); with a look frame: the look's q")
    s.add_argument("--look", choices=("auto", "always", "never"), default=None,
                   help="look first with the wrist camera: auto (when the cut zone is unsure; the config's "
                        "default), always, never")
    s.add_argument("--out", type=Path, default=Path("plan.json"))
    s.add_argument("--use-labels", action="store_true", help="plan from labels.json instead of perception")
    s.add_argument("--method", choices=("auto", "tpmv2", "geometric"), default=None)
    s.add_argument("--deterministic", action="store_true",
                   help="leave wall-clock timings out of plan.json, so equal inputs give equal bytes")
    s.add_argument("--config", type=Path, default=None, help="pipeline YAML (default configs/pipeline.yaml)")
    s.add_argument("--model", type=Path, default=None, help="TPMv2 RPN .onnx (default: the shipped model)")

    s = _sub(subs, "simulate", "Offline pick simulations on generated plants.", "harvest simulate --scenes 200 --seed 0 --robot ur5 --workers 2 --out runs/ur5")
    s.add_argument("--scenes", type=int, default=10)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--robot", default="ur5")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--use-labels", action="store_true")
    s.add_argument("--method", choices=("auto", "tpmv2", "geometric"), default=None)
    s.add_argument("--backend", choices=("local", "ray"), default="local")
    s.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    s.add_argument("--parquet", action="store_true", help="also write results.parquet")
    s.add_argument("--split", choices=("all", "train", "heldout", "style"), default="all",
                   help="generator parameter regions of the scenes (see harvest render --split)")
    s.add_argument("--looks", type=int, default=2,
                   help="at most this many wrist-camera looks per pick (look, then cut; default 2); 0: plan from "
                        "the far frame alone")
    s.add_argument("--look", choices=("auto", "always"), default="auto",
                   help="when to look: auto (the cut zone is unsure) or always (e.g. with --use-labels)")
    s.add_argument("--cycle", action="store_true",
                   help="a harvest cycle per plant: cut every ripe truss in turn, re-rendering after each cut")
    s.add_argument("--rail", action="store_true",
                   help="a pick out of reach moves the platform along the rail by the plan's rail_shift and "
                        "plans again, up to 3 moves (the row keeps the fixed-base answer)")

    s = _sub(subs, "view", "Show a plan in meshcat (live), or write a self-contained HTML.", "harvest view plan.json --html plan.html")
    s.add_argument("plan", type=Path)
    s.add_argument("--html", type=Path, default=None)

    s = _sub(subs, "eval", "Evaluate perception on a folder of labelled frames (TPMv2 Table 1).", "harvest eval data/heldout --method geometric --out eval/")
    s.add_argument("dataset_dir", type=Path)
    s.add_argument("--method", choices=("auto", "tpmv2", "geometric"), default="auto")
    s.add_argument("--out", type=Path, default=Path("eval"))
    s.add_argument("--limit", type=int, default=None)
    s.add_argument("--model", type=Path, default=None, help="TPMv2 RPN .onnx (or a folder with both graphs)")
    s.add_argument("--min-score", type=float, default=0.7, help="headline metrics count detections >= this (paper: 0.7)")

    s = _sub(subs, "train", "Train the TPMv2 network (needs the [train] extra).", "harvest train --config configs/train.yaml --out runs/tpmv2")
    s.add_argument("--config", type=Path, default=None)
    s.add_argument("--out", type=Path, default=Path("runs/tpmv2"))
    s.add_argument("--resume", action="store_true")
    s.add_argument("--device", default=None, help="cpu (default) or cuda: overrides the config's device")
    _interop_parsers(subs)
    return p


def _q_start(text: str | None, robot):
    import numpy as np

    from harvest.errors import HarvestError

    if text is None or text == "home":
        return None
    try:
        q = np.array([float(x) for x in text.replace(" ", "").split(",") if x], dtype=float)
    except ValueError:
        raise HarvestError(f"'{text}' is not a comma-separated list of numbers", field="--q-start") from None
    if len(q) != len(robot.joint_names):
        raise HarvestError(
            f"has {len(q)} values but {robot.name} has {len(robot.joint_names)} joints ({', '.join(robot.joint_names)})",
            field="--q-start",
        )
    return q


def cmd_render(a) -> int:
    from harvest.scene.dataset import render_dataset

    if a.count < 1:
        from harvest.errors import HarvestError

        raise HarvestError(f"must be >= 1, got {a.count}", field="--count")
    if a.look is not None:
        from harvest.sim.look_frame import render_look_from_plan

        folder = render_look_from_plan(a.look, a.seed, a.split, a.out)
        print(f"wrote the look frame {folder}")
        return EXIT_OK
    rc = None
    if a.view != "far" or a.style_share is not None:
        from dataclasses import replace

        from harvest.scene.render_config import load_render_config

        rc = load_render_config()
        if a.view != "far":
            rc = replace(rc, close_share=1.0 if a.view == "close" else 0.35)
        if a.style_share is not None:
            if not 0 <= a.style_share <= 1:
                from harvest.errors import HarvestError

                raise HarvestError(f"must lie in [0, 1], got {a.style_share}", field="--style-share")
            rc = replace(rc, style_share=a.style_share)
    paths = render_dataset(a.out, seed=a.seed, count=a.count, workers=a.workers, preview=a.preview, split=a.split,
                           render_config=rc)
    print(f"wrote {len(paths)} frame folder(s) under {a.out}")
    return EXIT_OK


def cmd_detect(a) -> int:
    import json

    from harvest.io.frame import detections_to_json, read_frame, write_json
    from harvest.perception import detect

    frame = read_frame(a.frame_dir, labels=bool(a.preview), scene=False)  # the preview draws the truth
    res = detect(frame, a.method, a.model)
    data = detections_to_json(res.detections, status=res.status.value, reason=res.reason, timings_ms=dict(res.timings_ms))
    if a.out:
        write_json(a.out, data)
        print(f"{len(res.detections)} bunch(es) -> {a.out}")
    else:
        print(json.dumps(data, indent=1))
    if a.preview:
        from harvest.eval.plots import draw_detections

        png = (a.out or Path("detections.json")).with_suffix(".png")
        draw_detections(frame, res.detections, png)
        print(f"preview -> {png}")
    if not res.detections:
        print(f"no bunch: {res.reason}", file=sys.stderr)
        return EXIT_NO_PLAN
    return EXIT_OK


def cmd_plan(a) -> int:
    from dataclasses import replace

    from harvest.io.frame import read_frame
    from harvest.io.plan import write_plan
    from harvest.motion.robot import load_robot
    from harvest.pick.pipeline import load_pipeline_config, plan_pick
    from harvest.types import PlanStatus

    cfg = load_pipeline_config(a.config)
    if a.method:
        cfg = replace(cfg, method=a.method)
    robot = load_robot(a.robot)
    q0 = _q_start(a.q_start, robot)
    frames = [read_frame(d, labels=a.use_labels, scene=False) for d in a.frame_dir]
    # with --q-start, the last of several frames is the look frame captured there (checked)
    look_frame = True if (len(frames) > 1 and q0 is not None and robot.T_flange_camera is not None) else None
    plan = plan_pick(frames[0] if len(frames) == 1 else frames, robot, q0, cfg, use_labels=a.use_labels,
                     model=a.model, look=a.look, look_frame=look_frame)
    write_plan(a.out, plan, robot, timings=not a.deterministic)
    t = plan.timings_ms.get("total", 0.0)
    if plan.status == PlanStatus.LOOK:
        lk = plan.look
        print(f"look: {plan.reason}; move {lk.trajectory.duration:.2f} s to look.q = "
              f"{','.join(f'{x:.5f}' for x in lk.q)} (plan.json -> {a.out})")
        return EXIT_LOOK
    if plan.status != PlanStatus.OK:
        print(f"no plan: {plan.status.value}: {plan.reason} (plan.json -> {a.out})")
        return EXIT_NO_PLAN
    dur = plan.motion.trajectory.duration if plan.motion and plan.motion.trajectory else 0.0
    print(f"ok: bunch {plan.target}, trajectory {dur:.2f} s, planned in {t:.0f} ms -> {a.out}")
    return EXIT_OK


def cmd_simulate(a) -> int:
    from harvest.sim.batch import SimOptions, simulate

    opts = SimOptions(
        scenes=a.scenes,
        seed=a.seed,
        robot=a.robot,
        workers=a.workers,
        out=a.out,
        use_labels=a.use_labels,
        method=a.method,
        split=a.split,
        looks=a.looks,
        look=a.look,
        cycle=a.cycle,
        rail=a.rail,
        backend=a.backend,
        address=a.address,
        parquet=a.parquet,
    )
    summary = simulate(opts)
    print(summary["table"])
    return EXIT_OK


def cmd_view(a) -> int:
    from harvest.viewer.view import view_plan

    result = view_plan(a.plan, html=a.html, live=a.html is None)
    if a.html is not None:
        print(f"wrote {result}")
    return EXIT_OK


def cmd_eval(a) -> int:
    from harvest.eval.evaluate import evaluate_dataset

    evaluate_dataset(a.dataset_dir, a.method, a.out, limit=a.limit, min_score=a.min_score, model=a.model)
    return EXIT_OK


def cmd_train(a) -> int:
    from harvest.config import CONFIG_DIR, load_config
    from harvest.train import TrainConfig, train

    cfg = load_config(a.config or CONFIG_DIR / "train.yaml", TrainConfig)
    if a.device:
        from dataclasses import replace

        cfg = replace(cfg, device=a.device)
        cfg.validate()
    path = train(cfg, a.out, resume=a.resume)
    print(f"model -> {path}")
    return EXIT_OK


# --- interop: recordings and cameras in, controller trajectories out (harvest.interop) --------


def _interop_parsers(subs) -> None:
    def pose_args(s: argparse.ArgumentParser) -> None:
        g = s.add_mutually_exclusive_group()
        g.add_argument("--camera-pose", type=Path, default=None, help="T.json: 4x4 T_base_camera (row-major lists)")
        g.add_argument("--robot", default=None, help="robot whose YAML `camera` mount gives T_base_camera (with --q)")
        s.add_argument("--q", default=None, help="comma-separated joint angles [rad] for --robot")

    s = _sub(subs, "import", "Import a RealSense .bag/.db3 or a ROS 1/2 bag as frame folders.",
             "harvest import walk.db3 --out frames/ --every 10 --camera-pose T_base_camera.json")
    s.add_argument("recording", type=Path)
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--every", type=int, default=1, help="keep every N-th colour/depth pair")
    s.add_argument("--start", type=int, default=0, help="skip the first S pairs")
    s.add_argument("--count", type=int, default=None, help="stop after K frames")
    s.add_argument("--topics", default=None, help="COLOR,DEPTH,INFO topics of a ROS bag (default: picked)")
    pose_args(s)

    s = _sub(subs, "capture", "Capture aligned frames from a connected RealSense (needs [realsense]).",
             "harvest capture --out frames/ --count 5 --camera-pose T_base_camera.json")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--count", type=int, default=1)
    pose_args(s)

    s = _sub(subs, "export", "Export plan.json as a JointTrajectory (JSON/YAML) or CSV, and print the cut pose.",
             "harvest export plan.json --format joint-trajectory --rate 125 --out traj.json")
    s.add_argument("plan", type=Path)
    s.add_argument("--format", choices=("joint-trajectory", "csv"), default="joint-trajectory")
    s.add_argument("--out", type=Path, default=None, help=".json, .yaml or .csv (default: stdout)")
    s.add_argument("--rate", type=float, default=None, help="resample at this rate [Hz] (default: the plan's samples)")


def _camera_pose(a):
    from harvest.errors import HarvestError

    if a.q is not None and a.robot is None:
        raise HarvestError("needs --robot", field="--q")
    if a.robot is not None:
        if a.q is None:
            raise HarvestError("--robot needs --q (the joint angles at capture)", field="--q")
        from harvest.interop.pose import camera_pose_from_robot

        return camera_pose_from_robot(a.robot, a.q)
    if a.camera_pose is not None:
        from harvest.interop.pose import read_camera_pose

        return read_camera_pose(a.camera_pose)
    return None


def cmd_import(a) -> int:
    from harvest.interop import import_recording

    topics = None if a.topics is None else tuple(t.strip() for t in a.topics.split(","))
    res = import_recording(a.recording, a.out, every=a.every, start=a.start, count=a.count, topics=topics,
                           T_base_camera=_camera_pose(a), progress=sys.stderr.isatty())
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    reasons: dict[str, int] = {}
    for sk in res.skipped:
        reasons[f"{sk.topic}: {sk.reason}"] = reasons.get(f"{sk.topic}: {sk.reason}", 0) + 1
    for why, n in sorted(reasons.items()):
        print(f"skipped {n} image(s): {why}")
    print(f"{len(res.frames)} frame(s) from {res.color_topic} + {res.depth_topic} "
          f"({'registered' if res.registered else 'aligned'} depth, {res.reader}) -> {a.out}")
    return EXIT_OK if res.frames else EXIT_NO_PLAN


def cmd_capture(a) -> int:
    from harvest.interop import capture

    frames = capture(a.out, a.count, T_base_camera=_camera_pose(a))
    print(f"{len(frames)} frame(s) -> {a.out}")
    return EXIT_OK


def cmd_export(a) -> int:
    import json

    from harvest.interop.export import cut_pose_stamped, export_plan, load_plan

    plan = load_plan(a.plan)
    if plan["trajectory"] is None:
        print(f"no trajectory in {a.plan}: {plan.get('status')}: {plan.get('reason')}")
        return EXIT_NO_PLAN
    data = export_plan(a.plan, a.format, rate=a.rate)
    if isinstance(data, str):  # csv
        text = data
    elif a.out is not None and a.out.suffix in (".yaml", ".yml"):
        import yaml

        text = yaml.safe_dump(data, sort_keys=False)
    else:
        text = json.dumps(data, indent=1) + "\n"
    cut = json.dumps(cut_pose_stamped(a.plan))
    if a.out is None:
        sys.stdout.write(text)
        print(f"cut pose (geometry_msgs/PoseStamped): {cut}", file=sys.stderr)
        return EXIT_OK
    from harvest.io.frame import write_atomic

    write_atomic(a.out, text)
    print(f"{a.format} -> {a.out}")
    print(f"cut pose (geometry_msgs/PoseStamped): {cut}")
    return EXIT_OK


COMMANDS = {
    "render": cmd_render,
    "detect": cmd_detect,
    "plan": cmd_plan,
    "simulate": cmd_simulate,
    "view": cmd_view,
    "eval": cmd_eval,
    "train": cmd_train,
    "import": cmd_import,
    "capture": cmd_capture,
    "export": cmd_export,
}


def _join_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in VALUE_OPTIONS and (nxt[:2].replace(".", "-")[1:2].isdigit() or nxt.startswith("-.")) and nxt.startswith("-"):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    from harvest.errors import HarvestError

    args = build_parser().parse_args(_join_values(list(sys.argv[1:] if argv is None else argv)))
    warnings.simplefilter("default")
    warnings.formatwarning = lambda msg, cat, *_a, **_k: f"warning: {msg}\n"
    try:
        return COMMANDS[args.cmd](args)
    except HarvestError as e:
        print(f"harvest {args.cmd}: invalid input: {e}", file=sys.stderr)
        return EXIT_INVALID
    except KeyboardInterrupt:
        print(f"harvest {args.cmd}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # last line of defence: one line, no traceback
        if os.environ.get("HARVEST_DEBUG"):
            raise
        print(f"harvest {args.cmd}: internal error: {type(e).__name__}: {e}", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
