"""Shared fixtures: the golden data of ../shared/data (skipped cleanly where absent)."""
from __future__ import annotations

from pathlib import Path

import pytest

from _data import SHARED_DATA


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"golden data not found at {SHARED_DATA} (it ships beside the repository, not in it)")
    return SHARED_DATA


@pytest.fixture(autouse=True)
def _restore_threads():
    import graspdens as gd

    yield
    gd.set_num_threads(0)
