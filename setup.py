"""Build hooks beside pyproject.toml (everything else is there):

- The wheel carries the top-level ``configs/`` and ``robots/`` YAMLs. They stay the editable source
  of truth at the project root; a built wheel gets copies under ``harvest/_resources/``, which
  :mod:`harvest.config` finds with ``importlib.resources``.
- The geometric method's kernels are compiled ahead of time: ``harvest/kernels.py`` becomes the
  C extension ``harvest._kernels_aot`` (``numba.pycc``), so that a ``harvest plan`` process never
  starts numba (~0.8 s). Where that compilation fails, the package installs without it and the
  kernels are jitted at run time, as before.
"""

import importlib.util
import os
import shutil
import sys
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


def kernel_extensions() -> list:
    os.environ["HARVEST_KERNELS"] = "build"  # the kernels' Python, not a stale extension, and no numba disk cache
    try:
        spec = importlib.util.spec_from_file_location("harvest.kernels", ROOT / "harvest" / "kernels.py")
        mod = importlib.util.module_from_spec(spec)
        sys.modules["harvest.kernels"] = mod  # not the package: harvest's dependencies are not here yet
        spec.loader.exec_module(mod)
        return [mod.build(str(ROOT / "harvest")).distutils_extension()]
    except Exception as e:  # noqa: BLE001 - any failure: install without it, jit at run time
        print(f"harvest: kernels not compiled ahead of time ({type(e).__name__}: {e}); numba will jit them",
              file=sys.stderr)
        return []
    finally:
        os.environ.pop("HARVEST_KERNELS", None)
        sys.modules.pop("harvest.kernels", None)


setup(cmdclass={"build_py": BuildPyWithResources}, ext_modules=kernel_extensions())
