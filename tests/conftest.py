"""Shared test fixtures: `shared_dir` finds the shared/ folder beside the checkout (CI, developers)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def find_shared_dir() -> Path | None:
    for cand in (REPO.parent / "shared", Path("/work/shared")):
        if (cand / "reference").is_dir():
            return cand
    return None


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    d = find_shared_dir()
    if d is None:
        pytest.skip("shared/ folder not found beside the checkout")
    return d
