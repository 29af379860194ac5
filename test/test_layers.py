"""The package's layers import only downward, and no module imports itself back through others.

core (the method, numpy/scipy) < bags (rosbag2 through rosbags, no rclpy) < experiments (scenarios,
suite, studies) < ros (rclpy adapters, nodes, the orchestrator) < cli (the `maxdt` command).
Read from the source with ast, every import counted, also those inside functions.
"""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "maxdt_ros"
LAYERS = ("core", "bags", "experiments", "ros", "cli")


def _layer(module: str) -> str:
    parts = module.split(".")[1:]  # drop "maxdt_ros"
    if not parts:
        return "package"  # maxdt_ros/__init__.py
    if parts[0] not in LAYERS:
        raise AssertionError(f"{module} is in no layer: put it under one of {', '.join(LAYERS)}")
    return parts[0]


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(PKG.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(module: str, path: Path, known: set[str]) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    base = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(tree):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                target = ".".join(anchor + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            names = [target] + [f"{target}.{a.name}" for a in node.names]
        for n in names:
            while n and n not in known:
                n = n.rpartition(".")[0]
            if n and n.startswith("maxdt_ros") and n != module:
                found.add(n)
    return found


def _graph():
    mods = _modules()
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def test_each_layer_imports_only_the_layers_below_it():
    rank = {name: i for i, name in enumerate(LAYERS)}
    bad = []
    for mod, deps in _graph().items():
        la = _layer(mod)
        if la == "package":
            continue
        for d in deps:
            lb = _layer(d)
            if lb != "package" and rank[lb] > rank[la]:
                bad.append(f"{mod} ({la}) imports {d} ({lb})")
    assert not bad, "\n".join(sorted(bad))


def test_no_import_cycles():
    graph = _graph()
    # Tarjan's strongly connected components
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in graph:
                continue
            # a package's __init__ re-exporting its own submodules is not a cycle
            if w.startswith(v + ".") or v.startswith(w + "."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in graph:
        if v not in index:
            visit(v)
    assert not sccs, "import cycles: " + "; ".join(" <-> ".join(c) for c in sccs)


@pytest.mark.parametrize("module", ["maxdt_ros.core.transfer", "maxdt_ros.experiments.suite"])
def test_the_checker_sees_real_imports(module):
    """The test above cannot pass by seeing nothing: known imports are found."""
    g = _graph()
    assert "maxdt_ros.core.pg" in g[module] or "maxdt_ros.core" in g[module]
