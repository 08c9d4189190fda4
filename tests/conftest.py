"""Fixtures and settings shared by every test (helpers that are plain functions and paths
live in tests/support.py).

Hypothesis runs with its default, randomised search locally; with ``CI`` set (as
``.ci/run`` does) it uses the ``ci`` profile: the same examples on every run, no example
database, so a CI result depends only on the commit.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings

from tests.support import SHARED_DATA

settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
if os.environ.get("CI"):
    settings.load_profile("ci")


@pytest.fixture(scope="session")
def shared_data():
    """``../shared/data`` (third-party reference data); the test skips, naming the path,
    when it is absent (a user's clone has none)."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"../shared/data is absent: {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def lbr_iiwa7_urdf(shared_data):
    """The LBR iiwa 7 R800's flattened URDF with its collision meshes (lbr_description,
    Apache-2.0) in ../shared/data; skips, naming the path, when absent."""
    urdf = shared_data / "lbr_iiwa7" / "iiwa7.urdf"
    if not urdf.is_file():
        pytest.skip(f"the LBR iiwa 7 meshes are absent: {urdf}")
    return urdf
