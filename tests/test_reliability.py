"""Every bad-input case of benchmarks/reliability.py gives a clear error or a failed result: no crash."""

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_no_bad_input_crashes(tmp_path):
    spec = importlib.util.spec_from_file_location("reliability", ROOT / "benchmarks" / "reliability.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.run(tmp_path)
    crashes = [r for r in res["rows"] if r[2] == "crash"]
    assert not crashes, crashes
    assert sum(sum(v.values()) for v in res["categories"].values()) >= 40
    # the invalid ones are reported as such, not silently accepted
    assert res["categories"]["png"].get("clear error") == 12
    assert res["categories"]["robot"].get("clear error") == 3
