"""The CLI as a user runs it: in a subprocess, checking exit codes and one-line errors."""

import json
import subprocess
import sys

import pytest

from harvest.cli import COMMANDS, EXIT_INVALID


def run(*args, cwd=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "harvest.cli", *map(str, args)], capture_output=True, text=True, cwd=cwd, timeout=timeout
    )


@pytest.mark.parametrize("cmd", sorted(COMMANDS))
def test_help_has_example(cmd):
    r = run(cmd, "--help")
    assert r.returncode == 0
    assert "example:" in r.stdout and f"harvest {cmd}" in r.stdout


def test_unknown_command_is_invalid_input():
    r = run("fly")
    assert r.returncode == EXIT_INVALID


def test_detect_missing_folder_one_line(tmp_path):
    r = run("detect", tmp_path / "nope")
    assert r.returncode == EXIT_INVALID
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "nope" in r.stderr


def test_detect_bad_camera_json(tmp_path):
    d = tmp_path / "f"
    d.mkdir()
    (d / "camera.json").write_text(json.dumps({"width": 640}))
    r = run("detect", d)
    assert r.returncode == EXIT_INVALID
    assert "camera.json" in r.stderr and "height" in r.stderr and "Traceback" not in r.stderr


def test_plan_unknown_robot(tmp_path):
    r = run("plan", tmp_path, "--robot", "r2d2")
    assert r.returncode == EXIT_INVALID
    assert "r2d2" in r.stderr and "ur5" in r.stderr and "Traceback" not in r.stderr


def test_plan_is_deterministic_byte_for_byte(tmp_path):
    r = run("render", "--seed", "21", "--count", "1", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    frame = tmp_path / "frame_000021"
    outs = []
    for i in range(2):
        out = tmp_path / f"plan{i}.json"
        r = run("plan", frame, "--robot", "ur5", "--use-labels", "--deterministic", "--out", out)
        # seed 21's labels give a verified plan: two identical failures would prove nothing
        assert r.returncode == 0, (r.stdout, r.stderr)
        (line,) = r.stdout.strip().splitlines()  # one line
        assert line.startswith("ok: bunch "), line
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    data = json.loads(outs[0])
    assert data["status"] == "ok" and data["target"] is not None
    traj = data["trajectory"]
    assert len(traj["q"]) > 10 and len(traj["q"][0]) == len(data["joint_names"]) and data["cut"] is not None
    for key in ("status", "reason", "robot", "urdf", "joint_names", "locked_joints", "flange_frame", "T_flange_tcp",
                "T_world_base", "T_base_camera", "q_start", "trajectory", "cut", "target", "detections", "timings_ms"):
        assert key in data, key
