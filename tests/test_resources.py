"""Shipped YAMLs: a checkout reads the top-level configs/ and robots/, a wheel its packaged copies.

scripts/check_wheel.sh (CI) proves the wheel end to end; these check the lookup itself.
"""

from __future__ import annotations

from pathlib import Path

import harvest.config as config


def test_checkout_reads_top_level_folders():
    root = Path(config.__file__).resolve().parent.parent
    if (root / "pyproject.toml").exists():  # a checkout, not an installed wheel
        assert config.CONFIG_DIR == root / "configs"
        assert config.ROBOTS_DIR == root / "robots"
    assert (config.CONFIG_DIR / "pipeline.yaml").is_file()
    assert (config.ROBOTS_DIR / "ur5.yaml").is_file()


def test_packaged_copy_wins_when_present(tmp_path, monkeypatch):
    pkg = tmp_path / "harvest"
    (pkg / "_resources" / "configs").mkdir(parents=True)
    monkeypatch.setattr(config.importlib.resources, "files", lambda name: pkg)
    assert config.resource_dir("configs") == pkg / "_resources" / "configs"
    assert config.resource_dir("robots") == config.PROJECT_ROOT / "robots"  # no packaged copy


def test_build_hook_ships_every_yaml():
    import ast

    root = Path(config.__file__).resolve().parent.parent
    setup = root / "setup.py"
    if not setup.exists():
        return  # an installed wheel: nothing to check here
    tree = ast.parse(setup.read_text())
    shipped = next(
        ast.literal_eval(n.value) for n in ast.walk(tree)
        if isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "RESOURCES" for t in n.targets)
    )
    assert set(shipped) == {"configs", "robots"}
    for name in shipped:
        assert list((root / name).glob("*.yaml")), name
