"""Shared fixtures: where the real ETH-UCY data is, a private cache, and L2 fixtures.

The real data is found through EGOTRAJ_BENCH_DATA (a data root holding `eth_ucy/`) or
a fallback data folder beside the repository (`shared_data_root`); tests that need it skip without it.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_root() -> Path | None:
    candidates = []
    if os.environ.get("EGOTRAJ_BENCH_DATA"):
        candidates.append(Path(os.environ["EGOTRAJ_BENCH_DATA"]))
    candidates.append(REPO_ROOT.parent / "shared" / "data")
    for root in candidates:
        if (root / "eth_ucy" / "splits").is_dir():
            return root
    return None


@pytest.fixture(scope="session")
def data_root() -> Path:
    root = shared_data_root()
    if root is None:
        pytest.skip("real ETH-UCY data not found (set EGOTRAJ_BENCH_DATA to a folder holding eth_ucy/)")
    return root


@pytest.fixture(scope="session")
def eth_ucy_dir(data_root: Path) -> Path:
    return data_root / "eth_ucy"


@pytest.fixture(autouse=True)
def private_cache(tmp_path_factory, monkeypatch):
    """Never write into the user's home cache from a test."""
    monkeypatch.setenv("EGOTRAJ_BENCH_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    root = shared_data_root()
    if root is not None:
        monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(root))
    else:
        monkeypatch.setenv("EGOTRAJ_BENCH_DATA", str(tmp_path_factory.getbasetemp() / "no-data"))


@pytest.fixture(autouse=True)
def no_top_level_model_packages():
    """`predictors/` and `leaderboard/` install as `egotraj_bench.predictors` / `.leaderboard`:
    a top-level `predictors` or `leaderboard` module means some code still uses the old names."""
    yield
    leaked = [name for name in ("predictors", "leaderboard") if name in sys.modules]
    assert not leaked, f"imported under the old top-level names: {leaked}"
