"""The package layout follows the data flow: no module imports one that (directly or through
others) imports it back, and the layers the code is split into import downward only.

Every module under ``src/quadrl`` is parsed (nothing is imported), and every ``import`` and
``from ... import`` counts, those inside functions too: a lazy import still ties the two
modules together.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parent.parent / "src"
PACKAGE = "quadrl"

FORBIDDEN = {
    "quadrl.rl": ("quadrl.eval", "quadrl.controllers", "quadrl.report", "quadrl.pipeline"),
    "quadrl.controllers": ("quadrl.rl", "quadrl.eval", "quadrl.report", "quadrl.pipeline"),
    "quadrl.policy": ("quadrl.controllers", "quadrl.rl", "quadrl.eval", "quadrl.report", "quadrl.pipeline"),
    "quadrl.envs": ("quadrl.rl", "quadrl.eval", "quadrl.report", "quadrl.pipeline", "quadrl.policy"),
    "quadrl.sim": ("quadrl.envs", "quadrl.controllers", "quadrl.policy", "quadrl.rl", "quadrl.tune", "quadrl.eval",
                   "quadrl.report", "quadrl.pipeline"),
}
"""Layer -> the layers above it that it must not import [the layer order: sim -> envs -> policy,
controllers -> rl, tune -> eval -> pipeline -> report -> cli; README "Layout"]."""


KNOWN_CYCLES: list[list[str]] = []
"""Cycles still there, each with its way out, so that this list only shrinks (the test fails
when one goes away, to have it removed here). Empty since ``EXPORTABLE`` moved to
``deploy/formats.py`` (``deploy.policy`` read it from its package's ``__init__``, which imports
``deploy.policy``)."""


def module_names(src: Path = SRC) -> dict[str, Path]:
    """Every module of the package, by dotted name (a package by its ``__init__``)."""
    names = {}
    for path in sorted((src / PACKAGE).rglob("*.py")):
        parts = path.relative_to(src).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names[".".join(parts)] = path
    return names


def _is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def imports_of(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` imports, anywhere in its body.
    ``from a import b`` is module ``a.b`` where that is a module, else ``a``."""

    def known(dotted: str) -> str | None:
        while dotted and dotted not in modules:  # import a.b.c of a package a.b: a.b
            dotted = dotted.rpartition(".")[0]
        return dotted or None

    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == PACKAGE:
                    found.add(known(alias.name))
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the module's own package upward
                package = name if _is_package(path) else name.rpartition(".")[0]
                for _ in range(node.level - 1):
                    package = package.rpartition(".")[0]
                base = f"{package}.{node.module}" if node.module else package
            else:
                base = node.module or ""
            if base.split(".")[0] != PACKAGE:
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in modules else known(base))
    found.discard(None)
    found.discard(name)
    return found


def import_graph(src: Path = SRC) -> dict[str, set[str]]:
    modules = module_names(src)
    return {name: imports_of(name, path, modules) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each as one cycle
    through them to show."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                components.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return [_cycle_through(graph, set(c)) for c in components]


def _cycle_through(graph: dict[str, set[str]], component: set[str]) -> list[str]:
    """One import cycle inside a strongly connected component, from its first module back to it."""
    start = min(component)
    paths = {start: [start]}
    frontier = [start]
    while frontier:  # breadth first: the shortest way back
        nxt = []
        for v in frontier:
            for w in sorted(graph[v] & component):
                if w == start:
                    return paths[v] + [start]
                if w not in paths:
                    paths[w] = paths[v] + [w]
                    nxt.append(w)
        frontier = nxt
    raise AssertionError("not a strongly connected component")  # pragma: no cover


def _within(module: str, layer: str) -> bool:
    return module == layer or module.startswith(layer + ".")


def violations(graph: dict[str, set[str]]) -> list[str]:
    """``importer -> imported`` for every import of a layer above the importer's."""
    found = []
    for importer, imported in sorted(graph.items()):
        for layer, above in FORBIDDEN.items():
            if _within(importer, layer):
                found += [f"{importer} -> {m}" for m in sorted(imported) if any(_within(m, a) for a in above)]
    return found


def test_every_module_parses_and_the_graph_sees_lazy_imports():
    graph = import_graph()
    assert "quadrl.cli" in graph and len(graph) > 50
    assert "quadrl.eval.protocol" in graph["quadrl.cli"]  # imported inside cmd_evaluate only


def test_no_import_cycles():
    found = cycles(import_graph())
    new = [c for c in found if c not in KNOWN_CYCLES]
    assert not new, "import cycles:\n" + "\n".join(" -> ".join(c) for c in new)
    gone = [c for c in KNOWN_CYCLES if c not in found]
    assert not gone, "no longer cycles (remove them from KNOWN_CYCLES):\n" + "\n".join(" -> ".join(c) for c in gone)


def test_layers_import_downward_only():
    found = violations(import_graph())
    assert not found, "imports of a higher layer:\n" + "\n".join(found)


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / PACKAGE / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


@pytest.mark.parametrize("files, expected", [
    # The old layout's circle: the environment's renderer flew its flights through the protocol.
    ({"__init__.py": "", "envs/__init__.py": "", "eval/__init__.py": "",
      "envs/gym_envs.py": "def render():\n    from quadrl.render import FlightRenderer\n",
      "render.py": "def render_flight():\n    from quadrl.eval.protocol import fly_batch\n",
      "eval/protocol.py": "from quadrl.envs.gym_envs import make_vector_env as _make\n"},
     [["quadrl.envs.gym_envs", "quadrl.render", "quadrl.eval.protocol", "quadrl.envs.gym_envs"]]),
    ({"__init__.py": "", "a.py": "from . import b\n", "b.py": "from .a import x\n"}, [["quadrl.a", "quadrl.b", "quadrl.a"]]),
    ({"__init__.py": "", "a.py": "import quadrl.b\n", "b.py": "x = 1\n"}, []),
])
def test_cycles_are_found_lazy_and_relative_ones_too(tmp_path, files, expected):
    assert cycles(import_graph(_write(tmp_path, files))) == expected


def test_the_old_layouts_layer_breaks_are_found(tmp_path):
    """What the layout was before the policy and pipeline packages: the learner selected runs by
    flying them with the protocol, and the learned controller read the learner's network."""
    files = {
        "__init__.py": "", "rl/__init__.py": "", "controllers/__init__.py": "", "eval/__init__.py": "",
        "rl/sac.py": "class Actor: ...\n",
        "rl/runs.py": "def select_best():\n    from quadrl.controllers.learned import LearnedController\n"
                      "    from quadrl.eval.protocol import evaluate\n",
        "rl/train.py": "def make_env():\n    from quadrl.controllers.velocity_commands import VelocityCommandVectorEnv\n",
        "controllers/learned.py": "from quadrl.rl.sac import Actor\n",
        "controllers/velocity_commands.py": "", "eval/protocol.py": "",
    }
    assert violations(import_graph(_write(tmp_path, files))) == [
        "quadrl.controllers.learned -> quadrl.rl.sac",
        "quadrl.rl.runs -> quadrl.controllers.learned",
        "quadrl.rl.runs -> quadrl.eval.protocol",
        "quadrl.rl.train -> quadrl.controllers.velocity_commands",
    ]
