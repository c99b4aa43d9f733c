"""The layout's rules, checked on the source (issue 18): every import of the three packages, at
module level or inside a function, is read with `ast` (nothing is imported, so a slow or broken
module cannot hide an edge).

- a service imports no other service: services talk over the bus (shared/messages.py) only, and a
  service's image carries only what it runs (the perception image no MuJoCo);
- the library below them (shared/) imports no service and no tool, the services no tool (ezreal/);
- no import cycles anywhere, lazy imports included: a cycle means two modules own one thing.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("ezreal", "services", "shared")


def modules() -> dict[str, Path]:
    out: dict[str, Path] = {}
    for pkg in PACKAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            parts = list(f.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = f
    return out


def import_graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project modules it imports (`from a.b import c` counts a.b.c when that is a
    module, else a.b). An import of one's own enclosing package is left out: Python runs a
    package's __init__ before any of its modules anyway, so that is not a dependency between two."""

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        edges: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for t in targets:
                r = resolve(t)
                if r is not None and r != name and not name.startswith(r + "."):
                    edges.add(r)
        graph[name] = edges
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[list[str]] = []
    counter = 0
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = counter
                    counter += 1
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.append(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    out.append(sorted(comp))
    return out


GRAPH = import_graph(modules())


def service(mod: str) -> str | None:
    parts = mod.split(".")
    return parts[1] if parts[0] == "services" and len(parts) > 1 else None


def test_no_service_imports_another_service():
    bad = sorted(f"{a} -> {b}" for a, bs in GRAPH.items() for b in bs
                 if service(a) and service(b) and service(a) != service(b))
    assert not bad, "services talk over the bus, never by import:\n" + "\n".join(bad)


def test_the_layers_point_down():
    bad = sorted(f"{a} -> {b}" for a, bs in GRAPH.items() for b in bs
                 if ((a.startswith(("services.", "shared.")) or a in ("services", "shared")) and b.startswith("ezreal"))
                 or (a.startswith("shared") and b.startswith("services")))
    assert not bad, "shared/ < services/ < ezreal/; an import the other way:\n" + "\n".join(bad)


def test_no_import_cycles():
    found = cycles(GRAPH)
    assert not found, "import cycles (one of each pair should own the thing):\n" + "\n".join(map(str, found))


def test_the_walk_sees_what_it_must():
    """The checks above can fail: the walker finds the edges and the cycles it is shown."""
    assert "shared.messages" in GRAPH["services.planner.node"]  # a plain module-level import
    assert "services.base_driver.sim" in GRAPH["ezreal.training.renderer"]  # a lazy one, inside a function
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_perception_service_runs_without_the_simulator():
    """What the import rule buys: the perception node and everything it loads at start import no
    MuJoCo, so a perception host (the GPU workstation, the robot's image) needs no simulator."""
    import subprocess
    import sys

    code = ("import sys; import services.perception.node, services.perception.cli, services.perception.calibration; "
            "import services.perception.encoders.compact; print(sorted(m for m in sys.modules "
            "if m.split('.')[0] == 'mujoco' or m.startswith(('services.base_driver', 'ezreal'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120,
                         check=True)
    assert out.stdout.strip() == "[]", out.stdout
