import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_ASSETS = ROOT.parent / "shared" / "assets"

# Tests write references and caches into a throwaway folder, never into the user's results/.
os.environ.setdefault("RESTIRJAX_ASSETS", str(SHARED_ASSETS))


@pytest.fixture(scope="session")
def assets_dir():
    return Path(os.environ["RESTIRJAX_ASSETS"])


@pytest.fixture
def results_dir(tmp_path):
    return tmp_path / "results"
