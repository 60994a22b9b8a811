"""Hidden state: loading a YAML imports no heavy backend, and importing the planner leaves
OMPL's process-wide log level alone. Each check runs in a fresh interpreter."""

from __future__ import annotations

import subprocess
import sys

import pytest

HEAVY = ("ompl", "pinocchio", "coal", "open3d", "onnxruntime", "meshcat", "torch")

LOADERS = {
    "pipeline.yaml": "from harvest.pick.pipeline import load_pipeline_config as f; f()",
    "motion.yaml": "from harvest.motion.motion_config import load_motion_config as f; f()",
    "motion.yaml (public API)": "import harvest; harvest.load_motion_config()",
    "robots/ur5.yaml": "from harvest.motion.robot_config import load_robot_config as f; f('ur5')",
    "plant.yaml": "from harvest.scene.plant_config import load_plant_config as f; f()",
    "geometric.yaml": "from harvest.perception.geometric_config import load_geometric_config as f; f()",
}


def _python(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("what", sorted(LOADERS))
def test_loading_a_yaml_imports_no_heavy_backend(what):
    code = LOADERS[what] + f"\nimport sys\nprint(sorted(m for m in {HEAVY!r} if m in sys.modules))"
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]", f"loading {what} imported {r.stdout.strip()}"


def test_importing_the_planner_keeps_the_ompl_log_level():
    r = _python(
        "from ompl import util as ou\n"
        "before = ou.getLogLevel()\n"
        "import harvest.motion.planning\n"
        "assert ou.getLogLevel() == before, (before, ou.getLogLevel())\n"
    )
    assert r.returncode == 0, r.stderr


def test_a_plan_process_imports_no_scipy_numba_or_open3d(tmp_path):
    """`harvest plan FRAME` as a robot cell runs it, once per target: the plan path uses the
    ahead-of-time kernels, numpy neighbour queries and shipped hulls, so none of the ~0.3-0.8 s
    imports starts (issue 28's cold start)."""
    from harvest.io.frame import write_frame
    from harvest.scene.dataset import make_scene

    frame = write_frame(tmp_path / "frame", make_scene(100009)[1].frame)
    code = (
        "import sys\nfrom harvest.cli import main\n"
        f"sys.argv = ['harvest', 'plan', {str(frame)!r}, '--out', {str(tmp_path / 'plan.json')!r}]\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'numba', 'llvmlite', 'open3d', 'torch'}))"
    )
    r = _python(code)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "plan.json").exists()
    imported = r.stdout.strip().splitlines()[-1]
    assert imported == "[]", f"a plan imported {imported} (numba: harvest._kernels_aot missing or stale? pip install -e .)"
