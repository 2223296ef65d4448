"""Shared fixtures. Qt is always offscreen in tests; real data is found beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

REPO = Path(__file__).resolve().parents[1]
REALDATA = REPO.parent / "shared" / "realdata"


@pytest.fixture
def realdata() -> Path:
    """The ../shared/realdata folder beside the checkout; skips (saying why) where absent."""
    if not REALDATA.is_dir():
        pytest.skip(f"real data not found at {REALDATA} (only present beside the dev checkout)")
    return REALDATA


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
