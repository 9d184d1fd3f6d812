"""The import graph of the tiheap package, checked against its layers.

    python scripts/import_graph.py [--modules] [--package DIR]

Reads every module of the package with `ast` (nothing is imported), collects
its imports of tiheap modules -- at module level, inside functions (a lazy
import is a dependency too) and under ``if TYPE_CHECKING:`` alike (an
annotation that names a module above is an arrow the wrong way, and two
modules naming each other a cycle) -- and prints the graph
between units: a top-level module (``records``, ``simulation``) or a
subpackage (``kernels``, ``output``, ``sweep``). It then reports

* cycles between modules (any two modules that import each other, directly
  or through others);
* upward arrows: a unit importing one of a higher layer in `LAYERS`;
* sideways arrows: a unit importing another of its own layer (units of one
  layer are beside each other and independent: baselines and output);
* units `LAYERS` does not place (a new module must be given its floor);

and exits with 1 if there is any, else 0. Layers, low to high, are the
README's order: params -> state -> kernels -> simulation -> job/cli, with
output above the simulation, the sweep above output (its store writes
through output's file and JSON helpers) and analysis free of Taichi below.
"""

from __future__ import annotations

import argparse
import ast
import sys
from collections import defaultdict
from collections.abc import Iterable, Mapping
from pathlib import Path

PACKAGE = "tiheap"

#: Floors, low to high. A unit may import units of lower floors only.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors",),  # the error types, nothing of tiheap
    ("devices", "provenance", "records", "schedules"),  # plain facts (records name their
    # errors; devices: the GPU devices, asked of the Vulkan and CUDA drivers by ctypes)
    ("callbacks", "params"),  # the callback protocol; the run description
    ("analysis", "backend"),  # NumPy/SciPy analysis; the choice of arch
    ("kernels", "observers", "state"),  # Taichi; observer plug-ins (host NumPy, below the loop)
    ("simulation",),  # the shake loop
    ("batch", "progress"),  # R runs in one State; progress callbacks and bars
    ("baselines", "output"),  # beside each other: bench baselines; writers and file helpers
    ("sweep",),  # the sweep and its store (writes through output's files and JSON)
    ("bench", "job", "movies"),  # commands over one floor below
    ("experiments",),  # the studies
    ("cli",),  # argument parsing
    ("__main__", PACKAGE),  # `python -m tiheap`; the package's public names
)


def layer_of(unit: str) -> int | None:
    for i, units in enumerate(LAYERS):
        if unit in units:
            return i
    return None


# ---- reading the package ----------------------------------------------------------


def module_name(path: Path, root: Path) -> str:
    """tiheap.output.writers for <root>/output/writers.py; tiheap for __init__.py."""
    parts = (PACKAGE, *path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(tree: ast.AST) -> Iterable[ast.Import | ast.ImportFrom]:
    """Every import statement, `if TYPE_CHECKING:` blocks and functions included."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            yield node
        stack.extend(ast.iter_child_nodes(node))


def module_graph(root: Path) -> dict[str, set[str]]:
    """{module: the tiheap modules it imports} of the package in `root`."""
    modules = {module_name(p, root): p for p in sorted(root.rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        is_pkg = path.name == "__init__.py"
        here = name.split(".") if is_pkg else name.split(".")[:-1]
        deps: set[str] = set()
        for node in _imports(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = here[:len(here) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else []))
                # `from . import x` names a module when x is one, else a name in mod.
                targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in modules else mod
                           for a in node.names]
            for t in targets:
                while t and t not in modules:  # tiheap.kernels.flight.launch -> ...flight
                    t = t.rpartition(".")[0]
                if t and t.split(".")[0] == PACKAGE and t != name:
                    deps.add(t)
        graph[name] = deps
    return graph


def unit_of(module: str) -> str:
    """The unit of a module: tiheap.output.writers -> output; tiheap -> tiheap."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else PACKAGE


def unit_graph(graph: Mapping[str, set[str]]) -> dict[str, set[str]]:
    units: dict[str, set[str]] = defaultdict(set)
    for mod, deps in graph.items():
        u = unit_of(mod)
        units[u] |= {unit_of(d) for d in deps} - {u}
    return dict(units)


# ---- checks -----------------------------------------------------------------------


def cycles(graph: Mapping[str, Iterable[str]]) -> list[list[str]]:
    """Strongly connected components with more than one node (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    on_stack: set[str] = set()
    stack: list[str] = []
    out: list[list[str]] = []
    counter = 0

    def visit(v: str) -> None:
        nonlocal counter
        index[v] = low[v] = counter
        counter += 1
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return sorted(out)


def arrows(modules: Mapping[str, set[str]]) -> tuple[list[str], list[str], list[str]]:
    """(upward, sideways, unplaced) of the module graph against `LAYERS`, each
    line naming the modules that make the arrow."""
    up, side = [], []
    unplaced = sorted({unit_of(m) for m in modules if layer_of(unit_of(m)) is None})
    for mod in sorted(modules):
        a = unit_of(mod)
        for dep in sorted(modules[mod]):
            b = unit_of(dep)
            la, lb = layer_of(a), layer_of(b)
            if a == b or la is None or lb is None:
                continue
            if lb > la:
                up.append(f"{a} (floor {la}) -> {b} (floor {lb}): {mod} imports {dep}")
            elif lb == la:
                side.append(f"{a} -> {b} (both floor {la}): {mod} imports {dep}")
    return up, side, unplaced


def report(root: Path, show_modules: bool = False) -> tuple[str, bool]:
    """The printed report and whether the graph is clean."""
    modules = module_graph(root)
    units = unit_graph(modules)
    lines = [f"{PACKAGE} import graph: {len(modules)} modules in {len(units)} units "
             f"(lazy and TYPE_CHECKING imports included)", "", "floors, low to high:"]
    lines += [f"  {i:2d}  {', '.join(u for u in floor)}" for i, floor in enumerate(LAYERS)]
    lines += ["", "units:"]
    for u in sorted(units, key=lambda u: (layer_of(u) if layer_of(u) is not None else -1, u)):
        lines.append(f"  {u} -> {', '.join(sorted(units[u])) or '(nothing)'}")
    if show_modules:
        lines += ["", "modules:"]
        lines += [f"  {m} -> {', '.join(sorted(d)) or '(nothing)'}"
                  for m, d in sorted(modules.items())]
    mod_cycles, unit_cycles = cycles(modules), cycles(units)
    up, side, unplaced = arrows(modules)
    problems = [("module cycles", [" <-> ".join(c) for c in mod_cycles]),
                ("unit cycles", [" <-> ".join(c) for c in unit_cycles]),
                ("upward arrows", up), ("sideways arrows", side),
                ("units without a floor (add them to LAYERS)", unplaced)]
    lines.append("")
    for title, items in problems:
        lines.append(f"{title}: {len(items) or 'none'}")
        lines += [f"  {x}" for x in items]
    ok = not any(items for _, items in problems)
    lines += ["", "OK: no cycle, no upward or sideways arrow" if ok else "NOT OK"]
    return "\n".join(lines), ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modules", action="store_true", help="also print the module graph")
    ap.add_argument("--package", type=Path,
                    default=Path(__file__).resolve().parents[1] / PACKAGE,
                    help="the package directory (default: the repository's tiheap/)")
    args = ap.parse_args(argv)
    text, ok = report(args.package, args.modules)
    print(text)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
