"""Bad input through the CLI and the public API: count clear errors, failed results and crashes.

    python benchmarks/reliability.py [--out runs/reliability]

Each case builds a broken input from a valid synthetic frame, runs it as a user would, and is
judged against its one promised outcome: 'clear error' (exit 2, one line naming the file and
field, no traceback), 'failed result' (exit 1 with the expected reason on one line), 'ok' where
the input is accepted (unknown camera.json fields and a corrupt model: the unbroken frame's
outcome plus a warning; NaN/inf/negative depth: the outcome of no data there). Anything else is
a 'broken promise' (another exit code or message) or a 'crash' (a traceback, exit 4). Prints a
table per category.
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


SAME = "same"
"""Expected outcome of an input that is accepted: the exit code and message of the unbroken frame."""


def message_line(r: subprocess.CompletedProcess, cmd: str) -> str:
    """The one line that carries the outcome: stderr's last line for an error or ``detect``'s
    "no bunch", stdout's last line otherwise (``plan``'s "ok: ..." / "no plan: ...")."""
    out, err = r.stdout.strip().splitlines(), r.stderr.strip().splitlines()
    if r.returncode == 2 or (cmd == "detect" and r.returncode == 1):
        return err[-1] if err else ""
    return out[-1] if out else ""


MESSAGE_PREFIX = {(2, "detect"): "harvest detect: invalid input: ", (2, "plan"): "harvest plan: invalid input: ",
                  (1, "detect"): "no bunch: ", (1, "plan"): "no plan: "}


def _judge(r: subprocess.CompletedProcess, cmd: str, expect: int | str, words: tuple[str, ...],
           base: subprocess.CompletedProcess | None = None, folder: Path | None = None,
           base_folder: Path | None = None) -> str:
    """The verdict of one CLI run against its one promised outcome.

    ``expect`` is the exit code (2 clear error, 1 failed result), or SAME: the input is accepted
    (exit code and message line of ``base``, the unbroken frame ``base_folder``; ``folder`` is the
    broken one), with ``words`` in a warning on
    stderr. Otherwise the message line starts as the README says and contains every one of
    ``words`` (the file path, the field, the reason). Anything else is 'broken promise'; a
    traceback or another exit code is a 'crash'."""
    if "Traceback" in r.stderr or r.returncode not in (0, 1, 2, 3):  # 3: look first (harvest plan)
        return "crash"
    line = message_line(r, cmd)
    if expect == SAME:
        assert base is not None
        same = line.replace(str(folder), "{d}") == message_line(base, cmd).replace(str(base_folder), "{d}")
        if r.returncode != base.returncode or not same:
            return "broken promise"
        return "ok" if all(w in r.stderr for w in words) else "broken promise"
    if r.returncode != expect or not line.startswith(MESSAGE_PREFIX[expect, cmd]):
        return "broken promise"
    if not all(w in line for w in words):
        return "broken promise"
    return {2: "clear error", 1: "failed result"}[expect]


def _edit_json(path: Path, fn: Callable[[dict], None]) -> None:
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


Case = tuple[str, str, Callable[[Path], None], tuple[str, ...], "int | str", tuple[str, ...]]


def cases(base: Path) -> list[Case]:
    """(category, name, break_fn(frame_dir), cli args, the one expected exit code or SAME, words the
    message line must contain; ``{d}`` is the broken frame folder)."""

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
    labels = (*plan, "--use-labels")  # q_start is checked after perception: reach it from labels
    out: list[Case] = []
    for args in (det, plan):
        tag = args[0]
        nothing = "no bunch: " if tag == "detect" else "no plan: no_detection: "
        out += [
            ("png", f"{tag}: truncated rgb.png", png_bytes("rgb.png", 0.4), args, 2, ("{d}/rgb.png: corrupt or truncated PNG",)),
            ("png", f"{tag}: empty rgb.png", png_bytes("rgb.png", 0.0), args, 2, ("{d}/rgb.png: corrupt or truncated PNG",)),
            ("png", f"{tag}: truncated depth.png", png_bytes("depth.png", 0.5), args, 2, ("{d}/depth.png: corrupt or truncated PNG",)),
            ("png", f"{tag}: empty depth.png", png_bytes("depth.png", 0.0), args, 2, ("{d}/depth.png: corrupt or truncated PNG",)),
            ("png", f"{tag}: 8-bit depth", depth_img(np.zeros((480, 640), np.uint8)), args, 2, ("{d}/depth.png: must be a 16-bit",)),
            ("png", f"{tag}: depth size differs", depth_img(np.zeros((240, 320), np.uint16)), args, 2,
             ("{d}: rgb.png is 640x480 but depth.png is 320x240",)),
            ("depth", f"{tag}: all-zero depth", depth_img(np.zeros((480, 640), np.uint16)), args, 1,
             (nothing + "no valid depth (all zero or NaN)",)),
            ("image", f"{tag}: black image", rgb_img(np.zeros((480, 640, 3), np.uint8)), args, 1,
             (nothing + "image is saturated or black",)),
            ("image", f"{tag}: saturated image", rgb_img(np.full((480, 640, 3), 255, np.uint8)), args, 1,
             (nothing + "image is saturated or black",)),
            ("camera", f"{tag}: missing fx", cam(lambda c: c.pop("fx")), args, 2, ("{d}/camera.json: field 'fx': missing",)),
            ("camera", f"{tag}: fy is a string", cam(lambda c: c.update(fy="615")), args, 2,
             ("{d}/camera.json: field 'fy': must be a number, got '615'",)),
            ("camera", f"{tag}: fx = 0", cam(lambda c: c.update(fx=0)), args, 2, ("{d}/camera.json: field 'fx': must be > 0",)),
            ("camera", f"{tag}: T_base_camera not rigid", cam(nonrigid), args, 2, ("{d}/camera.json: field 'T_base_camera': ",)),
            ("camera", f"{tag}: unknown extra fields", cam(lambda c: c.update(serial="x", model="D435i")), args, SAME,
             ("{d}/camera.json: ignoring unknown fields ['model', 'serial']",)),
        ]
    out += [
        ("frame", "plan: no plant at all", lambda d: (rgb_img(np.full((480, 640, 3), 90, np.uint8))(d), depth_img(np.full((480, 640), 3000, np.uint16))(d)), plan, 1,
         ("no plan: no_detection: no depth between",)),
        ("frame", "plan --use-labels: corrupt labels.json", lambda d: (d / "labels.json").write_text("{"), labels, 2,
         ("{d}/labels.json: invalid JSON",)),
        ("robot", "plan: unknown robot", lambda d: None, ("plan", "{d}", "--robot", "r2d2"), 2,
         ("unknown robot 'r2d2' (valid: panda, ur5",)),
        ("robot", "plan: robot YAML with lower > upper", lambda d: _bad_robot(d, "limits"), ("plan", "{d}", "--robot", "{d}/bad.yaml"), 2,
         ("{d}/bad.yaml: field 'limits.lower': lower must be < upper",)),
        ("robot", "plan: robot YAML with a missing URDF", lambda d: _bad_robot(d, "urdf"), ("plan", "{d}", "--robot", "{d}/bad.yaml"), 2,
         ("{d}/bad.yaml: field 'urdf': ", "nope.urdf")),
        ("q_start", "plan: q_start outside the limits", lambda d: None, (*labels, "--q-start", "0,-2.2,2,0.2,1.57,9"), 1,
         ("no plan: start_invalid: q_start outside the joint limits at ['wrist_3_joint']",)),
        ("q_start", "plan: q_start in collision (arm in the floor)", lambda d: None, (*labels, "--q-start", "0,0.9,0,0,0,0"), 1,
         ("no plan: start_invalid: q_start is in collision", "'floor'")),
        ("q_start", "plan: q_start with 3 values", lambda d: None, (*labels, "--q-start", "0,1,2"), 2,
         ("field '--q-start': has 3 values but ur5 has 6 joints",)),
        ("model", "detect auto: corrupt ONNX model", _corrupt_rpn, ("detect", "{d}", "--method", "auto", "--model", "{d}/m_rpn.onnx"), SAME,
         ("warning: TPMv2 model unavailable ({d}/m_rpn.onnx: cannot load ONNX model", "using the geometric method")),
        ("model", "detect tpmv2: missing ONNX model", lambda d: None, ("detect", "{d}", "--method", "tpmv2", "--model", "{d}/none_rpn.onnx"), 2,
         ("{d}/none_rpn.onnx: model file not found",)),
    ]
    return out


REFERENCE = {"detect auto: corrupt ONNX model": ("detect", "{d}", "--method", "geometric")}
"""For SAME cases whose reference is another command on the unbroken frame (the fallback's)."""


def _corrupt_rpn(d: Path) -> None:
    """A corrupt RPN beside a valid KPN, so that the warning is about the corrupt file."""
    (d / "m_rpn.onnx").write_bytes(b"not onnx")
    shutil.copy(ROOT / "harvest" / "models" / "tpmv2_kpn.onnx", d / "m_kpn.onnx")


def _bad_robot(d: Path, what: str) -> None:
    import yaml

    cfg = yaml.safe_load((ROOT / "robots" / "ur5.yaml").read_text())
    if what == "limits":
        cfg["limits"]["lower"][0] = 4.0
    else:
        cfg["urdf"] = "ur_description/urdf/nope.urdf"
    (d / "bad.yaml").write_text(yaml.safe_dump(cfg))


def api_cases(frame) -> list[tuple[str, str, Callable[[], object], object]]:
    """Public functions fed bad arrays: (category, name, call, promise). The promise is a callable
    giving the result the bad input must equal (accepted, treated as no data), or a field name:
    HarvestError naming it."""
    from dataclasses import replace

    from harvest.motion.robot import load_robot
    from harvest.perception import detect
    from harvest.pick.pipeline import plan_pick

    robot = load_robot("ur5")
    no_data = frame.depth.copy()
    no_data[::2] = 0.0
    f0 = replace(frame, depth=no_data)
    out: list[tuple[str, str, Callable[[], object], object]] = []
    for name, fill in (("NaN", np.nan), ("inf", np.inf), ("negative", -1.0)):
        d = frame.depth.copy()
        d[::2] = fill
        f = replace(frame, depth=d)
        out.append(("depth", f"detect: {name} depth", lambda f=f: detect(f, "geometric"), lambda: detect(f0, "geometric")))
        out.append(("depth", f"plan_pick: {name} depth", lambda f=f: plan_pick(f, robot), lambda: plan_pick(f0, robot)))
    out.append(("q_start", "plan_pick: NaN q_start", lambda: plan_pick(frame, robot, np.full(6, np.nan), use_labels=True), "q_start"))
    return out


def _outcome(res) -> tuple:
    return (res.status.value, res.reason, len(getattr(res, "detections", ())))


def run(out_dir: Path) -> dict:
    from harvest.errors import HarvestError
    from harvest.io.frame import write_frame
    from harvest.scene.dataset import make_scene

    _, rf = make_scene(6)  # a 640x480 frame with a ripe, reachable truss: the start checks are reached
    base = out_dir / "base"
    write_frame(base, rf.frame)
    results: dict[str, dict[str, int]] = {}
    rows = []
    refs: dict[tuple[str, ...], subprocess.CompletedProcess] = {}
    for cat, name, breaker, args, expect, words in cases(base):
        d = Path(tempfile.mkdtemp(dir=out_dir))
        shutil.rmtree(d)
        shutil.copytree(base, d)
        breaker(d)
        ref = None
        if expect == SAME:
            ref_args = tuple(a.format(d=base) for a in REFERENCE.get(name, args))
            if ref_args not in refs:
                refs[ref_args] = _cli(*ref_args)
            ref = refs[ref_args]
        r = _cli(*[a.format(d=d) for a in args])
        verdict = _judge(r, args[0], expect, tuple(w.format(d=d) for w in words), ref, d, base)
        rows.append((cat, name, verdict, r.returncode, message_line(r, args[0])[:160]))
        results.setdefault(cat, {}).setdefault(verdict, 0)
        results[cat][verdict] += 1
    for cat, name, fn, promise in api_cases(rf.frame):
        try:
            res = fn()
            if callable(promise):
                want = _outcome(promise())
                verdict = "ok" if _outcome(res) == want else "broken promise"
                msg = f"{_outcome(res)} (no data: {want})"
            else:
                verdict, msg = "broken promise", f"returned {res.status.value}: {res.reason[:100]}"
        except HarvestError as e:
            ok = not callable(promise) and e.field == promise
            verdict, msg = ("clear error" if ok else "broken promise"), str(e)[:140]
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
    print("\n| category | inputs | clear error | failed result | ok | broken promises | crashes |\n|---|---|---|---|---|---|---|")
    for cat, v in res["categories"].items():
        n = sum(v.values())
        print(f"| {cat} | {n} | {v.get('clear error', 0)} | {v.get('failed result', 0)} | {v.get('ok', 0)} | "
              f"{v.get('broken promise', 0)} | {v.get('crash', 0)} |")
    bad = sum(v.get("crash", 0) + v.get("broken promise", 0) for v in res["categories"].values())
    print(f"\ncrashes and broken promises: {bad}")
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
