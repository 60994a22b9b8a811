"""Every bad-input case of benchmarks/reliability.py keeps its one promise: the README's exit code
(2: invalid input, naming the file and field; 1: no plan / nothing found, with the reason; an
accepted input: the unbroken frame's outcome plus its warning) and message."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

README_TABLE = {  # README "Reliability": inputs per category by verdict ('ok' = accepted)
    "png": {"clear error": 12},
    "depth": {"failed result": 2, "ok": 6},
    "image": {"failed result": 4},
    "camera": {"clear error": 8, "ok": 2},
    "frame": {"clear error": 1, "failed result": 1},
    "robot": {"clear error": 3},
    "q_start": {"clear error": 2, "failed result": 2},
    "model": {"clear error": 1, "ok": 1},
}


def _load():
    spec = importlib.util.spec_from_file_location("reliability", ROOT / "benchmarks" / "reliability.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_every_bad_input_keeps_its_one_promise(tmp_path):
    res = _load().run(tmp_path)
    broken = [r for r in res["rows"] if r[2] in ("crash", "broken promise")]
    assert not broken, "\n".join(map(str, broken))
    assert res["categories"] == README_TABLE
    assert len(res["rows"]) == 45


class _Run:
    def __init__(self, code, out="", err=""):
        self.returncode, self.stdout, self.stderr = code, out, err


def test_judge_takes_one_exit_code_and_the_message():
    """The judge itself: the wrong exit code, a message without the file or field, a traceback,
    or an accepted input that changes the outcome are all caught."""
    judge = _load()._judge
    d = "/f"
    line = "harvest detect: invalid input: /f/camera.json: field 'fx': must be > 0, got 0"
    words = ("/f/camera.json: field 'fx': must be > 0",)
    assert judge(_Run(2, err=line), "detect", 2, words) == "clear error"
    assert judge(_Run(1, err="no bunch: no fruit found"), "detect", 2, words) == "broken promise"
    assert judge(_Run(2, err=line.replace("'fx'", "'fy'")), "detect", 2, words) == "broken promise"
    assert judge(_Run(2, err=line.replace("/f/camera.json: ", "")), "detect", 2, words) == "broken promise"
    assert judge(_Run(2, err="Traceback (most recent call last):\n" + line), "detect", 2, words) == "crash"
    assert judge(_Run(4, err="harvest detect: internal error: x"), "detect", 2, words) == "crash"
    plan = "no plan: start_invalid: q_start outside the joint limits at ['wrist_3_joint'] (plan.json -> /f/p.json)"
    assert judge(_Run(1, out=plan), "plan", 1, ("no plan: start_invalid: q_start outside",)) == "failed result"
    assert judge(_Run(1, out=plan.replace("start_invalid", "no_detection")), "plan", 1,
                 ("no plan: start_invalid: q_start outside",)) == "broken promise"
    base = _Run(1, err="no bunch: no fruit found")
    warn = "warning: /f/camera.json: ignoring unknown fields ['serial']\nno bunch: no fruit found"
    same = judge.__globals__["SAME"]
    assert judge(_Run(1, err=warn), "detect", same, ("ignoring unknown fields",), base, Path(d), Path("/b")) == "ok"
    assert judge(_Run(1, err="no bunch: no fruit found"), "detect", same, ("ignoring unknown fields",), base,
                 Path(d), Path("/b")) == "broken promise"  # the warning is missing
    assert judge(_Run(2, err=warn), "detect", same, ("ignoring unknown fields",), base, Path(d), Path("/b")) == "broken promise"
