"""Fixtures: the bundled default policy exported once per session (real `export_bundle`)."""

from __future__ import annotations

from pathlib import Path

import pytest

from training.bundled import default_bundle_path
from training.export import export_bundle

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def exported_default(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("exported") / "default"
    export_bundle(default_bundle_path(), out)
    return out
