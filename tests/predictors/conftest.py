"""One torch thread for the predictor tests: the test models are tiny and op-overhead bound,
so extra threads only add synchronisation stalls."""

from __future__ import annotations

import pytest


@pytest.fixture(autouse=True)
def one_thread():
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
