"""Where the tests find the real data sets (never copied into the repo): ``PLOT_DATA_DIR``, or
``../shared/datasets`` beside the checkout; and the mark of the tests that need them."""

from __future__ import annotations

import os
from pathlib import Path

import pytest


def _shared_data_dir() -> Path:
    configured = os.environ.get("PLOT_DATA_DIR")
    if configured:
        return Path(configured)
    return Path(__file__).resolve().parents[2].parent / "shared" / "datasets"


SHARED = _shared_data_dir()
needs_shared = pytest.mark.skipif(
    not (SHARED / "adult" / "adult.data").is_file(), reason=f"no shared data sets at {SHARED}"
)
