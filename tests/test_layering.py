"""The layering of DESIGN.md ("Layering, one way only"), read from the source with ``ast``.

- ``dem`` imports nothing of ``homogenization``, ``fem``, ``workflows``;
- ``homogenization`` imports ``dem`` and nothing of ``fem``, ``workflows``;
- ``fem`` imports nothing of ``workflows``; of ``homogenization`` only the material-point
  interface (:data:`FEM_HOMOGENIZATION`), of ``dem`` only the modules that are not the microscale
  model but shared by every layer (:data:`FEM_DEM`): the process schedule that DEM scenes and the
  FE model both read, the versions of the provenance attributes and the one atomic file write;
- ``workflows`` may import all.

Every import counts for the layering: at module level, inside functions, under
``if __name__ == "__main__":`` and ``importlib.import_module("...")`` with a literal name. The
import-time graph (module-level imports, without the ``__main__`` and ``TYPE_CHECKING`` blocks)
must have no cycle; in ``homogenization`` and ``fem`` neither may the graph with the imports inside
functions (a function-level import does not hide a cycle there). Modules are found by walking the
package folders, so a module that is added, moved or renamed is checked without a change here.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAMESPACE = "multisinter"
PACKAGES = ("dem", "homogenization", "fem", "workflows")

# what each layer must not import (DESIGN.md, "Layering, one way only")
FORBIDDEN = {
    "dem": {"homogenization", "fem", "workflows"},
    "homogenization": {"fem", "workflows"},
    "fem": {"workflows"},
    "workflows": set(),
}
# the material-point interface: the FE model takes any backing through this protocol
FEM_HOMOGENIZATION = {f"{NAMESPACE}.homogenization.material_point"}
# the modules of dem that fem may use: the process schedule (one object read by DEM scenes and the
# FE model), the library versions of the provenance attributes, the atomic file write
FEM_DEM = {f"{NAMESPACE}.dem.{m}" for m in ("schedule", "versions", "atomic")}


# the packages whose graph has no cycle even through the imports inside functions
NO_HIDDEN_CYCLE = ("homogenization", "fem")


@dataclass(frozen=True)
class Import:
    """One import of one of our modules: the module it names, its line and where it stands:
    ``"module"`` (runs when the importing module is imported), ``"function"`` (inside a function),
    ``"main"`` (under ``if __name__ == "__main__":``, only where the module runs as a program) or
    ``"typing"`` (under ``if TYPE_CHECKING:``, never at run time)."""

    target: str
    line: int
    where: str

    @property
    def at_import(self) -> bool:
        return self.where == "module"


def _modules() -> dict[str, Path]:
    """``{"multisinter.dem.kernels": path, ...}`` for every ``.py`` file under the packages."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if "__pycache__" in parts:
                continue
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([NAMESPACE, *parts])] = path
    return out


MODULES = _modules()


def _ours(name: str) -> str | None:
    """``name`` as a module of ours in the namespace (a bare ``dem.x`` counts as
    ``multisinter.dem.x``), or ``None`` for another library."""
    head = name.split(".")[0]
    if head in PACKAGES:
        name = f"{NAMESPACE}.{name}"
    elif head != NAMESPACE:
        return None
    return name


def _resolve(base: str, names) -> list[str]:
    """The modules ``from base import names`` loads: ``base.name`` where that is a module of ours
    (a submodule), else ``base`` itself (a name defined in it)."""
    out = []
    for n in names:
        sub = f"{base}.{n}"
        out.append(sub if sub in MODULES else base)
    return out or [base]


def _is_main_guard(test) -> bool:
    return (
        isinstance(test, ast.Compare)
        and isinstance(test.left, ast.Name)
        and test.left.id == "__name__"
        and len(test.comparators) == 1
        and isinstance(test.comparators[0], ast.Constant)
        and test.comparators[0].value == "__main__"
    )


def _is_type_checking(test) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


class _Imports(ast.NodeVisitor):
    """Every import of one module's source, with whether it runs at import time."""

    def __init__(self, module: str, is_package: bool):
        self.package = module if is_package else module.rpartition(".")[0]
        self.found: list[Import] = []
        self._context: list[str] = []  # the enclosing functions and guarded blocks

    def _where(self) -> str:
        for kind in ("main", "typing", "function"):
            if kind in self._context:
                return kind
        return "module"

    def _add(self, names, line):
        for name in names:
            mod = _ours(name)
            if mod is not None:
                self.found.append(Import(mod, line, self._where()))

    def _function(self, node):
        self._context.append("function")
        self.generic_visit(node)
        self._context.pop()

    visit_FunctionDef = visit_AsyncFunctionDef = visit_Lambda = _function

    def visit_If(self, node):
        kind = (
            "main"
            if _is_main_guard(node.test)
            else "typing"
            if _is_type_checking(node.test)
            else None
        )
        if kind is None:
            self.generic_visit(node)
            return
        self.visit(node.test)
        self._context.append(kind)
        for stmt in node.body:
            self.visit(stmt)
        self._context.pop()
        for stmt in node.orelse:
            self.visit(stmt)

    def visit_Import(self, node):
        self._add([a.name for a in node.names], node.lineno)

    def visit_ImportFrom(self, node):
        if node.level:
            parts = self.package.split(".")
            base = parts[: len(parts) - (node.level - 1)]
            base = ".".join(base + ([node.module] if node.module else []))
        else:
            base = _ours(node.module or "")
            if base is None:
                return
        self._add(_resolve(base, [a.name for a in node.names]), node.lineno)

    def visit_Call(self, node):
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
        if (
            name in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            self.found.append(Import(node.args[0].value, node.lineno, self._where() + "-call"))
        self.generic_visit(node)


def _imports(module: str) -> list[Import]:
    path = MODULES[module]
    v = _Imports(module, path.name == "__init__.py")
    v.visit(ast.parse(path.read_text(encoding="utf-8"), filename=str(path)))
    return [i for i in v.found if _ours(i.target) is not None]


IMPORTS = {m: _imports(m) for m in MODULES}


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == NAMESPACE else None


def _violation(module: str, target: str) -> str | None:
    """Why ``module`` may not import ``target`` (``None``: it may)."""
    src, dst = _layer(module), _layer(target)
    if dst is None or dst == src:
        return None
    if dst in FORBIDDEN[src]:
        return f"{src} imports nothing of {dst}"
    if src == "fem" and dst == "homogenization" and target not in FEM_HOMOGENIZATION:
        return f"fem uses only the material-point interface {sorted(FEM_HOMOGENIZATION)}"
    if src == "fem" and dst == "dem" and target not in FEM_DEM:
        return f"fem uses no dem module but {sorted(FEM_DEM)}"
    return None


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (``[a, b, ..., a]``) per strongly connected component of ``graph`` that has one
    (Tarjan's algorithm, iterative)."""
    index, low, on_stack, stack, sccs = {}, {}, set(), [], []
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
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        m = stack.pop()
                        on_stack.discard(m)
                        comp.append(m)
                        if m == node:
                            break
                    if len(comp) > 1 or node in graph[node]:
                        sccs.append(sorted(comp))
    return [_cycle_in(graph, set(c)) for c in sccs]


def _cycle_in(graph, comp: set[str]) -> list[str]:
    """A cycle through the first module of the component ``comp`` (breadth-first: the shortest)."""
    start = min(comp)
    prev = {start: None}
    queue = [start]
    while queue:
        node = queue.pop(0)
        for child in sorted(graph[node] & comp):
            if child == start:
                path = [node]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return [start, *reversed(path[:-1]), start] if node != start else [start, start]
            if child not in prev:
                prev[child] = node
                queue.append(child)
    return sorted(comp)


def test_the_packages_are_found():
    for pkg in PACKAGES:
        assert f"{NAMESPACE}.{pkg}" in MODULES, f"no {pkg}/__init__.py under {ROOT}"
    assert len(MODULES) > 4 * len(PACKAGES)


def test_the_layering_is_one_way():
    bad = []
    for module, imports in sorted(IMPORTS.items()):
        for imp in imports:
            why = _violation(module, imp.target)
            if why:
                where = MODULES[module].relative_to(ROOT)
                bad.append(f"{where}:{imp.line}: {module} imports {imp.target} ({why})")
    assert not bad, "imports against the layering of DESIGN.md:\n" + "\n".join(bad)


def test_the_import_graph_has_no_cycle():
    graph = {
        m: {i.target for i in imps if i.at_import and i.target in MODULES}
        for m, imps in IMPORTS.items()
    }
    cycles = _cycles(graph)
    assert not cycles, "module-level import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_cycle_hides_in_function_level_imports():
    inside = {m for m in MODULES if _layer(m) in NO_HIDDEN_CYCLE}
    graph = {
        m: {i.target for i in IMPORTS[m] if i.where in ("module", "function")} & inside
        for m in inside
    }
    cycles = _cycles(graph)
    assert not cycles, (
        f"import cycles in {NO_HIDDEN_CYCLE} through imports inside functions (move what both "
        "need into one module, or invert the dependency):\n"
        + "\n".join(" -> ".join(c) for c in cycles)
    )


def test_the_checks_see_what_they_check():
    """The checker on small sources: a function-level import counts for the layering, not for
    the import-time graph; relative imports resolve to their modules; cycles are reported."""
    src = (
        "from . import kernels\n"
        "from .. import fem\n"
        "def f():\n"
        "    from multisinter.workflows.store import model_version\n"
        'if __name__ == "__main__":\n'
        "    import multisinter.fem.die\n"
    )
    v = _Imports("multisinter.dem.x", False)
    v.visit(ast.parse(src))
    got = [(i.target, i.where) for i in v.found]
    assert got == [
        ("multisinter.dem.kernels", "module"),
        ("multisinter.fem", "module"),
        ("multisinter.workflows.store", "function"),
        ("multisinter.fem.die", "main"),
    ]
    assert _violation("multisinter.dem.x", "multisinter.workflows.store")
    assert _violation("multisinter.fem.die", "multisinter.homogenization.rve")
    assert _violation("multisinter.fem.die", "multisinter.dem.kernels")
    assert _violation("multisinter.fem.die", "multisinter.dem.schedule") is None
    assert _violation("multisinter.workflows.x", "multisinter.fem.die") is None
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c", "a"]]
    assert _cycles({"a": {"a"}}) == [["a", "a"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
