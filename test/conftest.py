"""Fixtures shared by several test files."""
import pytest


@pytest.fixture
def one_torch_thread():
    """Small LSTMs and the filter's tiny batched ops (the Cholesky above all) run fastest on one
    torch thread; several threads stall on a shared, busy CPU."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
