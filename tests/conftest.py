import os

import pytest
import torch

# keep CI deterministic and light on a 2-core machine
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
os.environ.setdefault("WANDB_MODE", "offline")

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared")


@pytest.fixture
def straight_scene():
    from feax.testing import straight_road_scene

    return straight_road_scene()
