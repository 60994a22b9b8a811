import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.skipif(shutil.which("ruff") is None and not (Path(sys.executable).parent / "ruff").exists(), reason="ruff not installed (pip install -e .[dev])")
def test_ruff_clean():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    r = subprocess.run([ruff, "check", "harvest", "tests", "benchmarks"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.skipif(shutil.which("mypy") is None and not (Path(sys.executable).parent / "mypy").exists(), reason="mypy not installed (pip install -e .[dev])")
def test_mypy_clean():
    """The package ships py.typed: mypy (pyproject's [tool.mypy]) finds no error in harvest/."""
    r = subprocess.run([sys.executable, "-m", "mypy"], cwd=ROOT, capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]


def _long_signatures(source: str) -> list[tuple[str, int, bool]]:
    """(name, parameters, explained) of every function with more than 7 parameters: explained
    when the line above it (or its decorators) is a ``# N parameters: why`` comment."""
    import ast

    lines = source.split("\n")
    out = []
    for n in ast.walk(ast.parse(source)):
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef):
            a = n.args
            k = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
            k -= bool(a.args) and a.args[0].arg in ("self", "cls")
            if k > 7:
                first = (n.decorator_list[0].lineno if n.decorator_list else n.lineno) - 1
                above = lines[first - 1].strip() if first else ""
                out.append((n.name, k, above.startswith(f"# {k} parameters: ")))
    return out


def test_no_function_takes_more_than_seven_parameters_without_saying_why():
    bad = [f"{p.relative_to(ROOT)}: {name} ({k})" for p in sorted((ROOT / "harvest").rglob("*.py"))
           for name, k, ok in _long_signatures(p.read_text()) if not ok]
    assert not bad, "more than 7 parameters and no '# N parameters: why' above:\n" + "\n".join(bad)
    # the check itself sees a long signature and its comment
    assert _long_signatures("def f(a, b, c, d, e, f, g, h):\n    pass\n") == [("f", 8, False)]
    assert _long_signatures("# 8 parameters: a kernel\ndef f(a, b, c, d, e, f, g, h):\n    pass\n") == [("f", 8, True)]
