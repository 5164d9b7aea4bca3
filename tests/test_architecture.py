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
    assert len(top) <= 6, top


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
