"""Bad input through the CLI and the public API: count clear errors, failed results and crashes.

    python benchmarks/reliability.py [--out runs/reliability]

Each case builds a broken input from a valid synthetic frame, runs it as a user would, and is
judged: 'clear error' (exit 2, one line naming the file or field, no traceback), 'failed result'
(exit 1 with a reason, or an API result with a status that is not ok), 'ok' where the input is
acceptable (unknown camera.json fields), or 'crash' (anything else). Prints a table per category.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parent.parent


def _cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    import os

    return subprocess.run(
        [sys.executable, "-m", "harvest.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def _judge(r: subprocess.CompletedProcess, expect: tuple[int, ...], names: tuple[str, ...]) -> str:
    err = r.stderr.strip().splitlines()
    if "Traceback" in r.stderr or r.returncode not in (0, 1, 2):
        return "crash"
    if r.returncode not in expect:
        return "crash"
    if r.returncode == 2:
        last = err[-1] if err else ""
        return "clear error" if any(n in last for n in names) else "crash"
    if r.returncode == 1:
        return "failed result"
    return "ok"


def _edit_json(path: Path, fn: Callable[[dict], None]) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def cases(base: Path) -> list[tuple[str, str, Callable[[Path], None], tuple[str, ...], tuple[int, ...], tuple[str, ...]]]:
    """(category, name, break_fn(frame_dir), cli args, expected exit codes, words the error must name)."""

    def png_bytes(name: str, cut: float):
        def f(d: Path) -> None:
            b = (d / name).read_bytes()
            (d / name).write_bytes(b[: int(len(b) * cut)])

        return f

    def depth_img(arr: np.ndarray):
        return lambda d: Image.fromarray(arr).save(d / "depth.png")

    def rgb_img(arr: np.ndarray):
        return lambda d: Image.fromarray(arr).save(d / "rgb.png")

    def cam(fn: Callable[[dict], None]):
        return lambda d: _edit_json(d / "camera.json", fn)

    def nonrigid(c: dict) -> None:
        c["T_base_camera"][0][0] = 2.0

    det = ("detect", "{d}", "--method", "geometric")
    plan = ("plan", "{d}", "--robot", "ur5", "--out", "{d}/plan.json")
    out = []
    for args in (det, plan):
        tag = args[0]
        out += [
            ("png", f"{tag}: truncated rgb.png", png_bytes("rgb.png", 0.4), args, (2,), ("rgb.png",)),
            ("png", f"{tag}: empty rgb.png", png_bytes("rgb.png", 0.0), args, (2,), ("rgb.png",)),
            ("png", f"{tag}: truncated depth.png", png_bytes("depth.png", 0.5), args, (2,), ("depth.png",)),
            ("png", f"{tag}: empty depth.png", png_bytes("depth.png", 0.0), args, (2,), ("depth.png",)),
            ("png", f"{tag}: 8-bit depth", depth_img(np.zeros((480, 640), np.uint8)), args, (2,), ("depth.png",)),
            ("png", f"{tag}: depth size differs", depth_img(np.zeros((240, 320), np.uint16)), args, (2,), ("same size",)),
            ("depth", f"{tag}: all-zero depth", depth_img(np.zeros((480, 640), np.uint16)), args, (1,), ()),
            ("image", f"{tag}: black image", rgb_img(np.zeros((480, 640, 3), np.uint8)), args, (0, 1), ()),
            ("image", f"{tag}: saturated image", rgb_img(np.full((480, 640, 3), 255, np.uint8)), args, (0, 1), ()),
            ("camera", f"{tag}: missing fx", cam(lambda c: c.pop("fx")), args, (2,), ("fx",)),
            ("camera", f"{tag}: fy is a string", cam(lambda c: c.update(fy="615")), args, (2,), ("fy",)),
            ("camera", f"{tag}: fx = 0", cam(lambda c: c.update(fx=0)), args, (2,), ("fx",)),
            ("camera", f"{tag}: T_base_camera not rigid", cam(nonrigid), args, (2,), ("T_base_camera",)),
            ("camera", f"{tag}: unknown extra fields", cam(lambda c: c.update(serial="x", model="D435i")), args, (0, 1), ()),
        ]
    out += [
        ("frame", "plan: no plant at all", lambda d: (rgb_img(np.full((480, 640, 3), 90, np.uint8))(d), depth_img(np.full((480, 640), 3000, np.uint16))(d)), plan, (1,), ()),
        ("frame", "plan --use-labels: corrupt labels.json", lambda d: (d / "labels.json").write_text("{"), (*plan, "--use-labels"), (2,), ("labels.json",)),
        ("robot", "plan: unknown robot", lambda d: None, ("plan", "{d}", "--robot", "r2d2"), (2,), ("r2d2",)),
        ("robot", "plan: robot YAML with lower > upper", lambda d: _bad_robot(d, "limits"), ("plan", "{d}", "--robot", "{d}/bad.yaml"), (2,), ("limits",)),
        ("robot", "plan: robot YAML with a missing URDF", lambda d: _bad_robot(d, "urdf"), ("plan", "{d}", "--robot", "{d}/bad.yaml"), (2,), ("urdf",)),
        ("q_start", "plan: q_start outside the limits", lambda d: None, (*plan, "--q-start", "0,-2.2,2,0.2,1.57,9"), (1,), ()),
        ("q_start", "plan: q_start in collision (arm in the floor)", lambda d: None, (*plan, "--q-start", "0,0.9,0,0,0,0"), (1,), ()),
        ("q_start", "plan: q_start with 3 values", lambda d: None, (*plan, "--q-start", "0,1,2"), (2,), ("--q-start",)),
        ("model", "detect auto: corrupt ONNX model", lambda d: (d / "m_rpn.onnx").write_bytes(b"not onnx"), ("detect", "{d}", "--method", "auto", "--model", "{d}/m_rpn.onnx"), (0, 1), ()),
        ("model", "detect tpmv2: missing ONNX model", lambda d: None, ("detect", "{d}", "--method", "tpmv2", "--model", "{d}/none_rpn.onnx"), (2,), ("none_rpn.onnx",)),
    ]
    return out


def _bad_robot(d: Path, what: str) -> None:
    import yaml

    cfg = yaml.safe_load((ROOT / "robots" / "ur5.yaml").read_text())
    if what == "limits":
        cfg["limits"]["lower"][0] = 4.0
    else:
        cfg["urdf"] = "ur_description/urdf/nope.urdf"
    (d / "bad.yaml").write_text(yaml.safe_dump(cfg))


def api_cases(frame) -> list[tuple[str, str, Callable[[], object]]]:
    """Public functions fed bad arrays: must return a failed result or raise HarvestError."""
    from dataclasses import replace

    from harvest.motion.robot import load_robot
    from harvest.perception import detect
    from harvest.pick.pipeline import plan_pick

    robot = load_robot("ur5")
    out = []
    for name, fill in (("NaN", np.nan), ("inf", np.inf), ("negative", -1.0)):
        d = frame.depth.copy()
        d[::2] = fill
        f = replace(frame, depth=d)
        out.append(("depth", f"detect: {name} depth", lambda f=f: detect(f, "geometric")))
        out.append(("depth", f"plan_pick: {name} depth", lambda f=f: plan_pick(f, robot)))
    out.append(("q_start", "plan_pick: NaN q_start", lambda: plan_pick(frame, robot, np.full(6, np.nan))))
    return out


def run(out_dir: Path) -> dict:
    from harvest.errors import HarvestError
    from harvest.io.frame import write_frame
    from harvest.scene.dataset import make_scene

    _, rf = make_scene(7)
    base = out_dir / "base"
    write_frame(base, rf.frame)
    results: dict[str, dict[str, int]] = {}
    rows = []
    for cat, name, breaker, args, expect, names in cases(base):
        d = Path(tempfile.mkdtemp(dir=out_dir))
        shutil.rmtree(d)
        shutil.copytree(base, d)
        breaker(d)
        r = _cli(*[a.format(d=d) for a in args])
        verdict = _judge(r, expect, names)
        rows.append((cat, name, verdict, r.returncode, (r.stderr.strip().splitlines() or [""])[-1][:140]))
        results.setdefault(cat, {}).setdefault(verdict, 0)
        results[cat][verdict] += 1
    for cat, name, fn in api_cases(rf.frame):
        try:
            res = fn()
            verdict = "failed result" if getattr(res, "status", None) not in ("ok",) else "ok"
            msg = f"{res.status.value}: {res.reason[:100]}"
        except HarvestError as e:
            verdict, msg = "clear error", str(e)[:140]
        except Exception as e:  # noqa: BLE001 - this is what we count
            verdict, msg = "crash", f"{type(e).__name__}: {e}"[:140]
        rows.append((cat, name, verdict, "-", msg))
        results.setdefault(cat, {}).setdefault(verdict, 0)
        results[cat][verdict] += 1
    return {"categories": results, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="harvest-reliability-"))
    out.mkdir(parents=True, exist_ok=True)
    res = run(out)
    for cat, name, verdict, code, msg in res["rows"]:
        print(f"{verdict:14s} exit={code!s:2s} [{cat}] {name}: {msg}")
    print("\n| category | inputs | clear error | failed result | ok | crashes |\n|---|---|---|---|---|---|")
    for cat, v in res["categories"].items():
        n = sum(v.values())
        print(f"| {cat} | {n} | {v.get('clear error', 0)} | {v.get('failed result', 0)} | {v.get('ok', 0)} | {v.get('crash', 0)} |")
    crashes = sum(v.get("crash", 0) for v in res["categories"].values())
    print(f"\ncrashes: {crashes}")
    sys.exit(1 if crashes else 0)


if __name__ == "__main__":
    main()
