# SPDX-License-Identifier: Apache-2.0
"""Paths the Python tests share; CTest sets them (tests/python/CMakeLists.txt)."""
import os

import pytest

SOURCE = os.environ.get("MLID_SOURCE_DIR", os.path.join(os.path.dirname(__file__), "..", ".."))
CLI = os.environ.get("MLID_CLI", "")
DATA = os.environ.get("MLID_SHARED_DATA", os.path.join(SOURCE, "..", "shared", "data", "real"))
REQUIRE_DATA = os.environ.get("MLID_REQUIRE_REFERENCE_DATA", "0") in ("1", "ON", "TRUE")


def source_path(*parts):
    return os.path.join(SOURCE, *parts)


def data_path(*parts):
    """A shared reference record; skips (or fails, when the data are required) without it."""
    path = os.path.join(DATA, *parts)
    if not os.path.exists(path):
        if REQUIRE_DATA:
            pytest.fail(f"reference data required but missing: {path}")
        pytest.skip(f"reference data not found: {path}")
    return path


@pytest.fixture
def cli():
    if not CLI or not os.path.exists(CLI):
        pytest.fail(f"MLID_CLI must name the built mlid tool (got '{CLI}')")
    return CLI
