"""Build hook: the wheel carries the top-level ``configs/`` and ``robots/`` YAMLs.

They stay the editable source of truth at the project root; a built wheel gets copies under
``harvest/_resources/``, which :mod:`harvest.config` finds with ``importlib.resources``.
Everything else is in pyproject.toml.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
RESOURCES = ("configs", "robots")  # top-level folders -> harvest/_resources/<name>/*.yaml


class BuildPyWithResources(build_py):
    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return  # an editable install reads the top-level folders directly
        for name in RESOURCES:
            dst = Path(self.build_lib) / "harvest" / "_resources" / name
            dst.mkdir(parents=True, exist_ok=True)
            for src in sorted((ROOT / name).glob("*.yaml")):
                shutil.copy2(src, dst / src.name)

    def get_outputs(self, include_bytecode: bool = True) -> list[str]:
        outputs = list(super().get_outputs(include_bytecode))
        if not getattr(self, "editable_mode", False):
            for name in RESOURCES:
                outputs += [
                    str(Path(self.build_lib) / "harvest" / "_resources" / name / src.name)
                    for src in sorted((ROOT / name).glob("*.yaml"))
                ]
        return outputs


setup(cmdclass={"build_py": BuildPyWithResources})
