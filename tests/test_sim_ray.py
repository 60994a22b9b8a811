"""The Ray backend gives the same rows as the local backend (issue: scale-out on Ray)."""

import pytest

from harvest.sim.batch import SimOptions, load_rows, simulate

ray = pytest.importorskip("ray", reason="the [ray] extra is not installed (pip install -e .[ray])")


def _strip(rows):
    return {s: {k: v for k, v in r.items() if k not in ("timings_ms", "worker")} for s, r in rows.items()}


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


DIES_ONCE, DIES_ALWAYS = 84, 85


@pytest.mark.slow
def test_ray_retries_a_dead_worker_once_then_records_an_error(tmp_path, monkeypatch):
    """A task whose worker is killed (kill -9 of itself) is retried once by Ray: seed 84 dies on
    its first try and its retry gives the real row; seed 85 dies on both tries and becomes the
    error row. Each try leaves ``marks/<seed>.<pid>``."""
    import harvest.sim.ray_backend as ray_backend

    marks = tmp_path / "marks"
    marks.mkdir()
    real = ray_backend._scene_task

    def task(seed, robot, use_labels, method, *rest, _marks=str(marks), _real=real, _once=DIES_ONCE, _always=DIES_ALWAYS):
        # defined here so that Ray ships it by value to its worker processes
        import os
        import pathlib
        import signal

        d = pathlib.Path(_marks)
        if seed == _always or (seed == _once and not list(d.glob(f"{seed}.*"))):
            (d / f"{seed}.{os.getpid()}").write_text("")
            os.kill(os.getpid(), signal.SIGKILL)
        return _real(seed, robot, use_labels, method, *rest)

    monkeypatch.setattr(ray_backend, "_scene_task", task)
    summary = simulate(SimOptions(2, DIES_ONCE, "ur5", tmp_path / "ray", workers=1, use_labels=True, backend="ray"))
    rows = load_rows(tmp_path / "ray")
    deaths = {s: sorted(int(p.suffix[1:]) for p in marks.glob(f"{s}.*")) for s in (DIES_ONCE, DIES_ALWAYS)}
    # seed 84: one death, then the retry ran in a fresh worker to a real result
    assert len(deaths[DIES_ONCE]) == 1
    assert rows[DIES_ONCE]["failure"] != "error", rows[DIES_ONCE]["reason"]
    assert rows[DIES_ONCE]["worker"]["pid"] not in deaths[DIES_ONCE]  # (its worker may die later, running 85)
    # seed 85: exactly two tries (max_retries=1), in two processes, then the recorded error row
    assert len(deaths[DIES_ALWAYS]) == 2 and len(set(deaths[DIES_ALWAYS])) == 2
    r = rows[DIES_ALWAYS]
    assert r["failure"] == "error" and r["status"] == "error"
    assert r["reason"].startswith("ray task failed after a retry: "), r["reason"]
    assert summary["failures"]["error"] == 1 and summary["scenes"] == 2
    assert not ray.is_initialized()
