import pytest
from torch import Tensor, nn

import feax.components  # noqa: F401  (the built-in kinds register on import)
from feax.guidance.base import GUIDANCE, GuidanceOperator
from feax.registry import Registry, RegistryError, get_registry, registries
from feax.rewards.base import Reward


class _Base(nn.Module):
    pass


def test_register_and_build_by_class_name():
    reg = Registry("things", _Base)

    @reg.register
    class Alpha(_Base):
        def __init__(self, k: int = 1):
            super().__init__()
            self.k = k

    assert reg.list() == ["Alpha"]
    assert reg.get("Alpha") is Alpha
    assert reg.build("Alpha", k=3).k == 3
    assert "Alpha" in reg and len(reg) == 1


def test_duplicate_name_raises_naming_both_classes():
    reg = Registry("things", _Base)

    def make():
        class Beta(_Base):
            pass

        return Beta

    first, second = make(), type("Beta", (_Base,), {"__module__": "elsewhere"})
    reg.register(first)
    with pytest.raises(RegistryError, match="duplicate things name 'Beta'.*elsewhere"):
        reg.register(second)


def test_non_subclass_and_abstract_rejected():
    reg = Registry("guidance", GuidanceOperator)

    class NotGuidance(Reward):
        def forward(self, trajectories: Tensor, batch) -> Tensor:  # pragma: no cover
            return trajectories

    with pytest.raises(RegistryError, match="not a subclass of GuidanceOperator"):
        reg.register(NotGuidance)
    with pytest.raises(RegistryError, match="not a subclass"):
        reg.register(int)

    class StillAbstract(GuidanceOperator):
        pass

    with pytest.raises(RegistryError, match="abstract"):
        reg.register(StillAbstract)


def test_unknown_name_lists_registered():
    reg = Registry("things", _Base)
    with pytest.raises(RegistryError, match=r"unknown things 'Nope'; registered: \(none\)"):
        reg.get("Nope")


def test_all_kinds_exist():
    kinds = set(registries())
    assert {"denoisers", "encoders", "samplers", "guidance", "regularisers", "rewards", "selectors"} <= kinds
    assert get_registry("guidance") is GUIDANCE
    with pytest.raises(RegistryError, match="unknown component kind"):
        get_registry("spaceships")
