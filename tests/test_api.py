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


def test_a_clone_named_beadpress_does_not_shadow_the_package(tmp_path):
    """Python started in the parent of a clone called ``beadpress`` (src/ layout: the clone's top directory is
    no package) imports the installed package, whose API is all there."""
    clone = tmp_path / "beadpress"
    (clone / "src").mkdir(parents=True)
    (clone / "README.md").write_text("a clone\n")
    code = "import beadpress; print(beadpress.__file__); beadpress.run; beadpress.Config"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=tmp_path).stdout.strip()
    assert out.endswith("__init__.py") and not out.startswith(str(clone))
