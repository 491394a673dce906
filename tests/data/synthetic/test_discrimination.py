"""The benchmark discriminates (slow: PDM-Closed references for 96 scenes, then the scorer).

On 300 test scenes the note reports expert 0.939, PDM-Closed 0.932, constant velocity 0.479;
on 96 the bounds below leave room for sampling noise but still fail a benchmark that stopped
separating a good planner from a naive one.
"""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.slow


def test_expert_and_pdm_closed_score_high_constant_velocity_low():
    import torch

    from feax.data.synthetic.baselines import baseline_scores
    from feax.data.synthetic.generate import generate_shard_scenes

    torch.set_num_threads(1)
    scenes, _, _ = generate_shard_scenes(0, "test", 0, 96, 96, with_reference=True)
    s = baseline_scores(scenes)
    expert, pdm, cv = (float(s[b]["pdms"].mean()) for b in ("expert", "pdm_closed", "constant_velocity"))
    assert expert >= 0.90 and pdm >= 0.87, (expert, pdm)
    assert cv <= 0.65, cv
    assert expert - cv >= 0.3
