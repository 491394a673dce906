import pytest
import torch


@pytest.fixture(autouse=True)
def _one_thread():
    """The scorer's ops are small; on the shared 2-core machine two OpenMP threads mostly spin."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
