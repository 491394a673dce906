import os

import pytest
import torch
from hypothesis import settings

# keep CI deterministic and light on a 2-core machine
torch.set_num_threads(max(1, min(2, os.cpu_count() or 1)))
os.environ.setdefault("WANDB_MODE", "offline")

# property tests (hypothesis): a fixed set of examples in the default suite, so a run is
# reproducible; HYPOTHESIS_PROFILE=thorough draws many more, at random
settings.register_profile("default", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("thorough", max_examples=2000, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))


@pytest.fixture
def straight_scene():
    from feax.testing import straight_road_scene

    return straight_road_scene()
