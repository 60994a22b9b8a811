"""The Ray backend gives the same rows as the local backend (issue: scale-out on Ray)."""

import pytest

from harvest.sim.batch import SimOptions, load_rows, simulate

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed (pip install -e .[ray])")


def _strip(rows):
    return {s: {k: v for k, v in r.items() if k != "timings_ms"} for s, r in rows.items()}


@pytest.mark.slow
def test_ray_rows_equal_local_rows(tmp_path):
    local = simulate(SimOptions(4, 80, "ur5", tmp_path / "local", workers=2, use_labels=True))
    remote = simulate(SimOptions(4, 80, "ur5", tmp_path / "ray", workers=2, use_labels=True, backend="ray"))
    assert local["scenes"] == remote["scenes"] == 4
    a, b = _strip(load_rows(tmp_path / "local")), _strip(load_rows(tmp_path / "ray"))
    assert sorted(a) == sorted(b) == [80, 81, 82, 83]
    assert all(r["failure"] != "error" for r in b.values()), [r.get("reason") for r in b.values()]
    assert a == b
    assert not ray.is_initialized()  # the local instance we started was shut down
