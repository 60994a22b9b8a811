"""The package layout: one import direction (no cycles), and the viewer and the CLI as leaves.

The module graph is read from the source with ``ast``, counting function-level (lazy) imports
too: a lazy cycle is still a cycle, it only fails later.
"""

from __future__ import annotations

import ast
from pathlib import Path

import harvest

ROOT = Path(harvest.__file__).resolve().parent
LEAVES = ("harvest.cli", "harvest.viewer")


def _modules() -> dict[str, Path]:
    mods = {}
    for py in sorted(ROOT.rglob("*.py")):
        parts = ("harvest", *py.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = py
    return mods


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(name: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The harvest modules that module ``name`` imports (at any depth of its code)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            return  # annotations only: no import at run time
        if isinstance(node, ast.Import):
            for a in node.names:
                found.add(a.name)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            for a in node.names:
                sub = f"{base}.{a.name}"
                found.add(sub if sub in mods else base)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_text(), str(path)))
    # `import harvest.a.b` names the module harvest.a.b; keep only our own modules
    return {m for m in found if m in mods and m != name}


def import_graph() -> dict[str, set[str]]:
    mods = _modules()
    return {name: _imports(name, path, mods) for name, path in mods.items()}


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}  # 1 = on the stack, 2 = done
    stack: list[str] = []

    def dfs(u: str) -> list[str] | None:
        state[u] = 1
        stack.append(u)
        for v in sorted(graph[u]):
            if state.get(v) == 1:
                return [*stack[stack.index(v):], v]
            if v not in state and (found := dfs(v)):
                return found
        stack.pop()
        state[u] = 2
        return None

    for u in sorted(graph):
        if u not in state and (found := dfs(u)):
            return found
    return None


def test_graph_sees_imports():
    g = import_graph()
    assert "harvest.motion.robot" in g["harvest.motion.motion"]
    assert "harvest.sim.scene" in g["harvest.sim.batch"]
    assert "harvest.pick.pipeline" in g["harvest.sim.scene"]  # a function-level import counts


def test_no_import_cycle():
    cycle = _cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_cycle_finder_finds_one():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def _inside(mod: str, leaf: str) -> bool:
    return mod == leaf or mod.startswith(leaf + ".")


def test_viewer_and_cli_are_leaves():
    # Nothing imports the viewer or the CLI, except the CLI (and the viewer itself).
    for mod, deps in import_graph().items():
        if any(_inside(mod, leaf) for leaf in LEAVES):
            continue
        bad = sorted(d for d in deps if any(_inside(d, leaf) for leaf in LEAVES))
        assert not bad, f"{mod} imports {bad}"


def test_stage_packages():
    # The layout the README describes: one subpackage per stage.
    mods = _modules()
    for pkg in ("io", "scene", "perception", "motion", "pick", "sim", "viewer", "eval", "train"):
        assert f"harvest.{pkg}" in mods, pkg
    flat = sorted(m for m in mods if m.count(".") == 1 and (ROOT / f"{m.split('.')[1]}.py").exists())
    assert flat == ["harvest.cli", "harvest.config", "harvest.errors", "harvest.geometry", "harvest.kernels",
                    "harvest.types"]


LAYERS = (
    ("harvest.io", "harvest.geometry", "harvest.kernels", "harvest.types", "harvest.errors", "harvest.config"),
    ("harvest.scene", "harvest.perception"),
    ("harvest.motion",),
    ("harvest.pick",),
    ("harvest.sim", "harvest.interop", "harvest.eval", "harvest.train"),
    ("harvest.viewer", "harvest.cli"),
)
"""The layer order, bottom first: a module may import its own layer and those below it, never
one above (the package root's lazy re-exports aside)."""


def _layer(mod: str) -> int:
    best, depth = -1, -1
    for i, group in enumerate(LAYERS):
        for g in group:
            if _inside(mod, g) and len(g) > depth:
                best, depth = i, len(g)
    return best


def upward_imports(graph: dict[str, set[str]]) -> list[str]:
    return sorted(f"{m} -> {d}" for m, deps in graph.items() if m != "harvest"
                  for d in deps if d != "harvest" and _layer(d) > _layer(m))


def test_every_module_has_a_layer():
    assert [m for m in _modules() if m != "harvest" and _layer(m) < 0] == []


def test_layers_hold():
    assert upward_imports(import_graph()) == []


def test_layer_check_catches_a_reverted_move():
    # the two moves of issue 29, undone: PickPlan back in pick.pipeline, box IoU back in eval
    g = import_graph()
    g["harvest.io.plan"] = g["harvest.io.plan"] | {"harvest.pick.pipeline"}
    g["harvest.perception.auto"] = g["harvest.perception.auto"] | {"harvest.eval.metrics"}
    assert upward_imports(g) == ["harvest.io.plan -> harvest.pick.pipeline",
                                 "harvest.perception.auto -> harvest.eval.metrics"]
