import importlib

import harvest


def test_all_names_resolve():
    for name in harvest.__all__:
        assert getattr(harvest, name) is not None, name


def test_viewer_and_cli_are_leaves():
    # Nothing in the package may import the viewer or the CLI.
    import pathlib

    root = pathlib.Path(harvest.__file__).parent
    for py in root.rglob("*.py"):
        if py.name in ("viewer.py", "cli.py"):
            continue
        text = py.read_text()
        assert "harvest.viewer" not in text and "harvest.cli" not in text, py
    importlib.import_module("harvest.cli")
