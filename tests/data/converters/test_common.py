"""What both converters share: a scene outside the readers' limits is a skip with the reason."""

from __future__ import annotations

import numpy as np
import pytest

from feax.data.converters.common import ConversionSkip, scene_from_parts
from feax.data.scene import SceneFormatError
from feax.testing import straight_road_scene


def _parts(**changes):
    parts = {k: v for k, v in straight_road_scene("conv").to_arrays().items() if k != "format_version"}
    parts["token"], parts["log_name"] = "conv", "log"
    parts.update(changes)
    return parts


def test_a_scene_outside_the_limits_is_skipped_with_the_reason():
    far = _parts()["polygon_vertices"].copy()
    far[0] = (1500.0, 0.0)
    with pytest.raises(ConversionSkip, match="outside the scene format's limits: .*a position 1500 m from the ego"):
        scene_from_parts(**_parts(polygon_vertices=far))


def test_a_scene_breaking_the_format_is_a_bug_not_a_skip():
    with pytest.raises(SceneFormatError, match="ego_history") as ei:
        scene_from_parts(**_parts(ego_history=np.zeros((3, 3), np.float32)))
    assert not isinstance(ei.value, ConversionSkip)
    assert scene_from_parts(**_parts()).token == "conv"
