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
