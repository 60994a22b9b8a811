import importlib

import harvest


def test_all_names_resolve():
    for name in harvest.__all__:
        assert getattr(harvest, name) is not None, name


def test_all_is_unique_and_lazy_names_are_listed():
    assert len(harvest.__all__) == len(set(harvest.__all__))
    assert set(harvest._LAZY) <= set(harvest.__all__)


def test_cli_imports():
    importlib.import_module("harvest.cli")
