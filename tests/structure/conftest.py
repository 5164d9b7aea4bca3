"""Fixtures of the structure tests (helpers live in structure_helpers.py, importable by that unique name)."""

import os
import sys

import pytest

sys.path.insert(0, os.path.dirname(__file__))

from structure_helpers import random_dense_packing


@pytest.fixture(scope="session")
def amorphous():
    return random_dense_packing(500, seed=7)
