"""Fixtures shared by unit and integration tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
MISSIONS = sorted((ROOT / "missions").glob("*.json"))


@pytest.fixture(scope="session")
def mission_paths() -> list[Path]:
    assert MISSIONS, "missions/ is empty"
    return MISSIONS


def load_json(path: Path) -> Any:
    return json.loads(path.read_text())
