"""The package's import graph: no circles, and the lower layers never import the upper ones.

Every module under ``src/cospeech`` is parsed (not imported).  The rules:

* no circle among ``cospeech`` modules through module-level imports (those
  that run when the module is imported; imports inside functions, and under
  ``if TYPE_CHECKING:``, do not run then and are left out);
* nothing in ``diffusion/``, ``models/`` or ``data/`` imports ``eval/``,
  ``cli/`` or ``pipeline/`` — at module level or inside a function;
  and ``pipeline/`` never imports ``cli/`` (it calls the training and
  evaluation functions, not the command line).

``from pkg import name`` counts as importing ``pkg.name`` when that is a
module, else ``pkg`` itself.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
LOWER = ("cospeech.diffusion", "cospeech.models", "cospeech.data")
UPPER = ("cospeech.eval", "cospeech.cli", "cospeech.pipeline", "cospeech.studio")


def module_name(path: Path, root: Path = SRC) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def imports(source: str, name: str, is_package: bool, modules: set[str]) -> list[tuple[str, bool]]:
    """``[(imported cospeech module, module_level)]`` of one module's source.

    ``name``: the module's dotted name; ``is_package``: it is an
    ``__init__.py`` (relative imports start at itself); ``modules``: every
    known module name, to tell ``from pkg import submodule`` from
    ``from pkg import function``.
    """
    package = name.split(".") if is_package else name.split(".")[:-1]
    out: list[tuple[str, bool]] = []

    def visit(node, top: bool) -> None:
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            top = False
        elif isinstance(node, ast.If) and _is_type_checking(node):
            top = False
        if isinstance(node, ast.Import):
            out.extend((a.name, top) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            mod = ".".join(base + ([node.module] if node.module else []))
            for a in node.names:
                sub = f"{mod}.{a.name}"
                out.append((sub if sub in modules else mod, top))
        for child in ast.iter_child_nodes(node):
            visit(child, top)

    visit(ast.parse(source), True)
    return [(m, top) for m, top in out if m == "cospeech" or m.startswith("cospeech.")]


def import_graph(root: Path = SRC) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """``(module-level edges, all edges)``: module -> the cospeech modules it imports."""
    files = {module_name(p, root): p for p in sorted((root / "cospeech").rglob("*.py"))}
    names = set(files)
    top, every = {}, {}
    for name, path in files.items():
        found = imports(path.read_text(), name, path.name == "__init__.py", names)
        top[name] = sorted({m for m, t in found if t and m != name})
        every[name] = sorted({m for m, _ in found if m != name})
    return top, every


def cycles(graph: dict[str, list[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []
    counter = [0]

    def strong(v):  # recursion depth is bounded by the package's module count
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
            if w not in index:
                strong(w)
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def _in(name: str, prefixes) -> bool:
    return any(name == p or name.startswith(p + ".") for p in prefixes)


# --- the checker itself -----------------------------------------------------------------------

def test_the_checker_sees_relative_function_level_and_type_checking_imports():
    mods = {"cospeech", "cospeech.data", "cospeech.data.corpus", "cospeech.eval", "cospeech.eval.metrics"}
    src = ("from ..eval.metrics import jerk\n"
           "from .. import eval\n"
           "from . import corpus\n"
           "def f():\n    from cospeech.eval import metrics\n"
           "if TYPE_CHECKING:\n    import cospeech.eval\n"
           "import numpy\n")
    found = imports(src, "cospeech.data.world", False, mods)
    assert found == [("cospeech.eval.metrics", True), ("cospeech.eval", True), ("cospeech.data.corpus", True),
                     ("cospeech.eval.metrics", False), ("cospeech.eval", False)]
    pkg = imports("from .corpus import Corpus\nfrom . import corpus\n", "cospeech.data", True, mods)
    assert pkg == [("cospeech.data.corpus", True), ("cospeech.data.corpus", True)]


def test_the_checker_finds_a_circle(tmp_path):
    pkg = tmp_path / "cospeech"
    (pkg / "a").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a" / "__init__.py").write_text("")
    (pkg / "a" / "x.py").write_text("from .y import Y\n")
    (pkg / "a" / "y.py").write_text("from . import z\n")
    (pkg / "a" / "z.py").write_text("from cospeech.a.x import X\n")
    (pkg / "b.py").write_text("def f():\n    from .a import x\n")  # function level: not a module-level edge
    (pkg / "c.py").write_text("from . import b\n")
    top, every = import_graph(tmp_path)
    assert cycles(top) == [["cospeech.a.x", "cospeech.a.y", "cospeech.a.z"]]
    assert top["cospeech.b"] == [] and every["cospeech.b"] == ["cospeech.a.x"]


# --- the package ------------------------------------------------------------------------------

def test_no_import_circles_among_cospeech_modules():
    top, _ = import_graph()
    assert len(top) > 100  # the whole package was read
    assert cycles(top) == []


def test_diffusion_models_and_data_never_import_eval_cli_or_pipeline():
    _, every = import_graph()
    bad = {m: [i for i in imported if _in(i, UPPER)] for m, imported in every.items() if _in(m, LOWER)}
    assert {m: i for m, i in bad.items() if i} == {}


def test_the_pipeline_calls_functions_not_the_command_line():
    _, every = import_graph()
    bad = {m: [i for i in imported if _in(i, ("cospeech.cli",))] for m, imported in every.items()
           if _in(m, ("cospeech.pipeline",))}
    assert {m: i for m, i in bad.items() if i} == {}
