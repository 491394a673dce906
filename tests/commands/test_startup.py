"""Start-up budget: commands import only what they need (measured in `docs/scoring.md`).

Each check runs in a fresh interpreter and inspects `sys.modules` afterwards: the heavy
packages (torch for --help; torchmetrics and its text metrics, transformers, Lightning and OpenCV
for the scoring and validation paths) must not have been imported.
"""

import json
import subprocess
import sys

import pytest

HEAVY = ("transformers", "torchmetrics", "torchmetrics.text", "lightning", "lightning.pytorch", "cv2", "scipy.signal")


def _modules_after(code: str) -> set[str]:
    prog = f"import sys, json\n{code}\nprint(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", prog], capture_output=True, text=True, check=True, timeout=300)
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("argv", [["--help"], ["score", "--help"], ["validate", "--help"], ["reference", "--help"]])
def test_help_imports_no_torch(argv):
    code = f"import contextlib, io\nfrom feax.cli import main\nwith contextlib.redirect_stdout(io.StringIO()):\n    main({argv!r})"
    mods = _modules_after(code)
    assert "torch" not in mods and not mods & set(HEAVY)


def test_scoring_path_imports_no_heavy_package(tmp_path):
    from feax.data.scene import write_scene
    from feax.testing import straight_road_scene

    write_scene(tmp_path / "a.npz", straight_road_scene(token="a"))
    code = (
        "import contextlib, io\nfrom feax.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    assert main(['score', '--scenes', {str(tmp_path)!r}, '--expert', '--out', {str(tmp_path / 's.csv')!r}]) == 0\n"
        f"    assert main(['validate', {str(tmp_path / 'a.npz')!r}]) == 0\n"
        "import feax.scoring, feax.scoring.pdm_closed, feax.rewards, feax.metrics.functional"
    )
    mods = _modules_after(code)
    assert "torch" in mods  # it did score
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


def test_metric_classes_still_import_on_use():
    mods = _modules_after("from feax.metrics import PDMSMetrics\nassert PDMSMetrics.__name__ == 'PDMSMetrics'")
    assert "torchmetrics" in mods
