"""The reference builders and the shipped reference table."""

from __future__ import annotations

import numpy as np
import pytest

from beadpress.engine import lattice
from beadpress.structure import reference as R
from beadpress.structure import space_group
from beadpress.structure._references import compute_tables, tables


@pytest.mark.parametrize("x", [0.02, 0.0366, 0.05, 0.08])
def test_reference_ci16_is_i43d_with_one_orbit(x):
    box, pos = R.ci16(1, x)
    assert len(pos) == 16
    assert space_group(box, pos) == 220
    d = np.linalg.norm(pos[:, None] - pos[None] - np.round((pos[:, None] - pos[None]) / box) * box, axis=-1)
    np.fill_diagonal(d, np.inf)
    assert np.isclose(d.min(), 0.02)


@pytest.mark.parametrize("x", [0.02, 0.0366, 0.05])
def test_lattice_ci16_is_i43d_and_classified_ci16(x):
    """beadpress.engine.lattice's cI16 agrees with the reference builder here (an early version had space group 146)."""
    from beadpress.structure import identify

    box, pos = lattice.build("ci16", 1, 0.01, x=x)
    assert space_group(box, pos) == 220
    assert identify(box, pos).phase == "defect-free cI16"


def test_shipped_reference_table_is_up_to_date():
    shipped = tables()
    fresh = compute_tables()
    for key in ("labels", "family"):
        assert np.array_equal(shipped[key], fresh[key])
    for key in ("params", "noise", "raw", "smooth", "scale_raw", "scale_smooth"):
        np.testing.assert_allclose(shipped[key], fresh[key], rtol=1e-9, atol=1e-12, equal_nan=True)


def test_structure_package_does_not_import_the_engine():
    """Static check: beadpress.structure imports only itself, numpy/scipy/numba/moyopy/ase/gsd/freud, the stdlib
    (not subprocess: the symmetry search runs in-process) and beadpress.frames, the package's particle-file reader
    (which imports neither the engine nor the structure package)."""
    import ast
    import pathlib

    import beadpress.structure as pkg

    allowed = {"numpy", "scipy", "moyopy", "ase", "gsd", "freud", "__future__", "argparse", "contextlib", "dataclasses",
               "functools", "itertools", "json", "math", "numba", "os", "re", "sys", "tempfile", "concurrent",
               "threading", "llvmlite", "errno", "stat", "warnings", "importlib"}
    for path in pathlib.Path(pkg.__file__).parent.glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # relative: inside beadpress.structure
                    continue
                names = [node.module]
            else:
                continue
            for n in names:
                assert n.split(".")[0] in allowed or n == "beadpress.frames", f"{path.name} imports {n}"
