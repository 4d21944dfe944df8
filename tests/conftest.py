"""Shared fixtures. Tests that need ICT FaceKit skip with a reason when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

from toporig_cli.data.ict import find_ict
from toporig_cli.errors import DataError

SHARED_ICT = Path(__file__).resolve().parents[1].parent / "shared" / "ict-facekit"


@pytest.fixture(scope="session")
def ict_dir() -> Path:
    """The unpacked FaceXModel folder, from TOPORIG_ICT or ../shared/ict-facekit."""
    try:
        return find_ict(SHARED_ICT if SHARED_ICT.exists() else None)
    except DataError as exc:
        pytest.skip(f"ICT FaceKit is not available: {exc}")
