"""The package's boundaries: engine / study / structure, and kernels private to the engine."""

import ast
import pathlib
import subprocess
import sys

import beadpress

PKG = pathlib.Path(beadpress.__file__).parent


def _imports(path: pathlib.Path):
    """Absolute module names imported anywhere in ``path`` (relative imports resolved against the package)."""
    rel = path.relative_to(PKG.parent).with_suffix("")
    here = list(rel.parts[:-1]) if rel.name != "__init__" else list(rel.parts[:-1])
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = here[: len(here) - node.level + 1]
                yield ".".join(base + ([node.module] if node.module else []))
            else:
                yield node.module
                yield from (f"{node.module}.{a.name}" for a in node.names)


def _modules(sub: str):
    return sorted((PKG / sub).rglob("*.py"))


def test_tree_shows_engine_study_structure():
    subpackages = {p.name for p in PKG.iterdir() if (p / "__init__.py").exists()}
    assert {"engine", "study", "structure"} <= subpackages
    top = sorted(p.name for p in PKG.glob("*.py"))
    # the top level holds only what every package shares (a new module belongs in one of the three)
    assert set(top) <= {"__init__.py", "cli.py", "errors.py", "files.py", "frames.py", "provenance.py",
                        "subcommand.py"}, top


def test_engine_does_not_import_the_study():
    bad = [(p.name, m) for p in _modules("engine") for m in _imports(p) if m.startswith("beadpress.study")]
    assert not bad


def test_structure_imports_neither_engine_nor_study():
    bad = [(p.name, m) for p in _modules("structure") for m in _imports(p)
           if m.startswith(("beadpress.engine", "beadpress.study"))]
    assert not bad


def test_no_kernel_layout_constant_outside_the_kernels():
    """Offsets into kernel arrays (``A_*``, ``C_*``, ``P_*``, ``N*``) are read only inside ``_kernels``."""
    kernels = PKG / "engine" / "_kernels"
    bad = []
    for p in PKG.rglob("*.py"):
        if kernels in p.parents:
            continue
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "_k" \
                    and node.attr[:2] in ("A_", "C_", "P_") or (isinstance(node, ast.Attribute)
                                                                and node.attr in ("NACC", "NCPAR", "NCSTATE")):
                bad.append((p.name, node.attr))
            if isinstance(node, ast.ImportFrom) and node.module and "_kernels" in node.module:
                bad += [(p.name, a.name) for a in node.names if a.name[:2] in ("A_", "C_", "P_")]
    assert not bad


def test_importing_structure_does_not_load_the_engine():
    code = "import sys, beadpress.structure; print(any(m.startswith('beadpress.engine') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def _module_name(path: pathlib.Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts[:-1]) if rel.name == "__init__" else list(rel.parts)
    return ".".join(parts)


def _import_graph() -> dict:
    """{module: {modules of the package it imports}}, from every Import/ImportFrom anywhere in its file (function
    bodies and ``if`` blocks included); ``from a.b import c`` imports the module ``a.b.c`` when there is one, else
    ``a.b``.  Parent packages that an import also runs are not counted (their ``__init__`` only re-exports)."""
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}

    def owner(m):  # the module that defines m (m itself, or the nearest enclosing module)
        while m and m not in modules:
            m = m.rpartition(".")[0]
        return m

    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {owner(a.name) for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([node.module] if node.module else []))
                targets |= {owner(f"{base}.{a.name}") for a in node.names}
        graph[name] = {t for t in targets if t and t != name}
    return graph


def _cycles(graph: dict) -> list:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle_even_through_function_level_imports():
    graph = _import_graph()
    assert "beadpress.engine.limits" in graph["beadpress.engine.config"]  # the graph sees function-level imports
    assert not _cycles(graph)


def test_the_study_does_not_import_the_cli():
    bad = [(p.name, m) for p in _modules("study") for m in _imports(p) if m == "beadpress.cli"
           or m.startswith("beadpress.cli.")]
    assert not bad


def test_engine_modules_do_not_import_structure_at_load():
    """The engine calls structure identification only inside functions (``output.identify``), so loading the
    engine never loads it: no module-level import of ``beadpress.structure`` in ``engine/``, and importing the
    run loop leaves it unloaded."""
    bad = []
    for p in _modules("engine"):
        for node in ast.parse(p.read_text()).body:  # the statements run at import (not function bodies)
            for sub in ast.walk(node):
                if isinstance(sub, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                    break
                if isinstance(sub, ast.ImportFrom) and (sub.module or "").startswith("beadpress.structure") \
                        or isinstance(sub, ast.Import) and any(a.name.startswith("beadpress.structure")
                                                              for a in sub.names):
                    bad.append(p.name)
    assert not bad
    code = ("import sys, beadpress.engine.simulate, beadpress.engine.stability; "
            "print(any(m.startswith('beadpress.structure') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=PKG.parent).stdout
    assert out.strip() == "False"


def test_the_run_loop_holds_no_kick_certificate_or_identification():
    """_drive advances, samples and fires writers; the stop (certificate, kick) is the Stability updater's and
    the structure verdict the identify compute's (engine/updaters.py)."""
    import inspect

    from beadpress.engine import simulate

    src = inspect.getsource(simulate._drive)
    for call in (".kick(", ".certify(", "phase_summary", "hold_until", "stopped_record"):
        assert call not in src, call
