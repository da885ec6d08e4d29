"""Shared test fixtures. The tests mirror the packages (tests/scenes, tests/sensors, tests/datagen,
tests/trainer; the whole user's loop at the top); the data writers they share live beside this file
(`shard_fixtures`, `reader_fixtures`, `analytic_raycaster`) and are importable from every folder.
`shared_dir` finds the shared/ folder beside the checkout (CI, developers)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
if str(Path(__file__).parent) not in sys.path:  # the shared writers, for tests in the sub-folders
    sys.path.insert(0, str(Path(__file__).parent))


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
