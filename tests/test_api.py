"""The top-level Python API: its names are listed (dir) without loading the engine, and each resolves."""

import subprocess
import sys

import beadpress


def test_dir_lists_the_public_names_without_loading_the_engine():
    code = ("import sys, beadpress; d = dir(beadpress); print(sorted(set(beadpress.__all__) - set(d)), "
            "any(m.startswith('beadpress.engine') for m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[] False"


def test_every_public_name_resolves():
    for name in beadpress.__all__:
        assert getattr(beadpress, name) is not None, name
