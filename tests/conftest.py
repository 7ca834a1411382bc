"""Test configuration: a deterministic hypothesis profile for CI and the path to the shared references."""

import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=60, deadline=None, derandomize=True, print_blob=True,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.register_profile("dev", max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PLANEGEOM_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The project's shared reference folder (../shared, or $PLANEGEOM_SHARED); skips when absent."""
    if not SHARED.is_dir():
        pytest.skip(f"shared reference data not found at {SHARED} (set PLANEGEOM_SHARED to its location)")
    return SHARED
