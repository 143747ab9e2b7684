"""Fixtures shared by the unit tests."""

import pytest


@pytest.fixture()
def one_torch_thread():
    """One intra-op torch thread: on a shared 2-core machine 2 threads spin and run several times slower."""
    import torch

    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)
