"""Where data and caches live. One environment variable each, read at call time.

- `EGOTRAJ_BENCH_DATA`: the data root. It holds `eth_ucy/` (the Social-GAN text files,
  laid out as `raw/`, `splits/<fold>/<split>/`), `egotraj/` (EgoTraj-TBD L2 npz files),
  `t2fpv/` (T2FPV-ETH L2 npz files). Default: `~/.cache/egotraj-bench/data`.
- `EGOTRAJ_BENCH_CACHE`: generated data (simulated benchmarks) and trained checkpoints.
  Default: `~/.cache/egotraj-bench`.
"""

from __future__ import annotations

import os
from pathlib import Path

DATA_ENV = "EGOTRAJ_BENCH_DATA"
CACHE_ENV = "EGOTRAJ_BENCH_CACHE"


def cache_root() -> Path:
    value = os.environ.get(CACHE_ENV)
    return Path(value).expanduser() if value else Path.home() / ".cache" / "egotraj-bench"


def data_root() -> Path:
    value = os.environ.get(DATA_ENV)
    return Path(value).expanduser() if value else cache_root() / "data"


def source_dir(source: str) -> Path:
    """Folder of one data source (`eth_ucy`, `egotraj`, `t2fpv`) under the data root."""
    return data_root() / source
