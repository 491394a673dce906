"""A plugin installed as a real distribution (a *.dist-info with entry_points.txt on sys.path)."""

import sys
import textwrap

import pytest

from feax import registry
from feax.cli import main
from feax.guidance.base import GUIDANCE

PLUGIN = textwrap.dedent('''
    """A tiny external plugin: one guidance operator and one LightningModule using it."""
    import lightning as L
    import torch
    from feax.guidance.base import GUIDANCE, GuidanceOperator


    @GUIDANCE.register
    class EpTestSpeedGuidance(GuidanceOperator):
        """Penalises planned speed above a limit."""

        def __init__(self, weight: float = 1.0, limit: float = 10.0):
            super().__init__(weight)
            self.limit = limit

        def cost(self, x0, context):
            step = (x0[:, 1:, :2] - x0[:, :-1, :2]).norm(dim=-1) / 0.5
            return torch.relu(step - self.limit).square().mean(-1)


    class EpTestModule(L.LightningModule):
        def __init__(self, guidance: GuidanceOperator, lr: float = 0.1):
            super().__init__()
            self.guidance = guidance
''')

BROKEN = "raise ImportError('missing dependency xyz')\n"


def _install(tmp_path, name, module_name, source):
    (tmp_path / f"{module_name}.py").write_text(source)
    dist = tmp_path / f"{name.replace('-', '_')}-0.1.dist-info"  # wheel-style escaped name
    dist.mkdir()
    (dist / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[feax.plugins]\n{name} = {module_name}\n")


@pytest.fixture
def plugin_path(tmp_path, monkeypatch):
    _install(tmp_path, "feax-eptest", "feax_eptest_plugin", PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    GUIDANCE.unregister("EpTestSpeedGuidance")
    for key in [k for k in registry._loaded if "eptest" in k]:
        del registry._loaded[key]
    sys.modules.pop("feax_eptest_plugin", None)


def test_entry_point_registers_and_resolves_by_short_name(plugin_path, capsys):
    status = registry.load_plugins()
    assert any("feax-eptest" in k and v == "ok" for k, v in status.items())
    assert "EpTestSpeedGuidance" in GUIDANCE
    cfg = plugin_path / "cfg.yaml"
    cfg.write_text(
        textwrap.dedent("""
        model:
          class_path: EpTestModule
          init_args:
            guidance:
              class_path: EpTestSpeedGuidance
              init_args: {limit: 7.5}
    """)
    )
    assert main(["fit", "--config", str(cfg), "--print_config"]) == 0
    out = capsys.readouterr().out
    assert "class_path: feax_eptest_plugin.EpTestModule" in out
    assert "class_path: feax_eptest_plugin.EpTestSpeedGuidance" in out
    assert "limit: 7.5" in out
    assert main(["plugins", "list", "guidance"]) == 0
    listed = capsys.readouterr().out
    assert "EpTestSpeedGuidance" in listed and "feax_eptest_plugin" in listed and "Penalises planned speed" in listed


def test_broken_plugin_warns_and_cli_keeps_working(tmp_path, monkeypatch, capsys):
    _install(tmp_path, "feax-broken", "feax_broken_plugin", BROKEN)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.warns(RuntimeWarning, match=r"feax plugin feax-broken .*failed to load.*missing dependency xyz"):
            registry.load_plugins()
        assert main(["plugins", "list", "guidance"]) == 0
    finally:
        for key in [k for k in registry._loaded if "broken" in k]:
            del registry._loaded[key]


def test_duplicate_name_plugin_is_named(tmp_path, monkeypatch):
    dup = PLUGIN.replace("EpTestModule", "EpDupModule")
    _install(tmp_path, "feax-dup-a", "feax_dup_a", dup)
    _install(tmp_path, "feax-dup-b", "feax_dup_b", dup)
    monkeypatch.syspath_prepend(str(tmp_path))
    try:
        with pytest.warns(
            RuntimeWarning, match=r"feax plugin feax-dup-[ab] .*duplicate guidance name 'EpTestSpeedGuidance'"
        ):
            registry.load_plugins()
    finally:
        GUIDANCE.unregister("EpTestSpeedGuidance")
        for key in [k for k in registry._loaded if "dup" in k]:
            del registry._loaded[key]
        for m in ("feax_dup_a", "feax_dup_b"):
            sys.modules.pop(m, None)


def test_local_plugin_file_via_option(tmp_path, capsys):
    path = tmp_path / "my_guidance.py"
    path.write_text(
        PLUGIN.replace("EpTestSpeedGuidance", "LocalFileGuidance").replace("EpTestModule", "LocalFileModule")
    )
    try:
        assert main(["--plugins", str(path), "plugins", "list", "guidance"]) == 0
        assert "LocalFileGuidance" in capsys.readouterr().out
    finally:
        GUIDANCE.unregister("LocalFileGuidance")
        for key in [k for k in registry._loaded if "my_guidance" in k]:
            del registry._loaded[key]
