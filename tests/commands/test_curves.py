"""`feax curves`: learning curves read from a Lightning CSVLogger metrics.csv (hand-written here)."""

import cv2
import numpy as np
import pytest

from feax import viz
from feax.cli import main
from feax.evaluation.curves import curves_markdown, read_curve

# the CSVLogger layout: train rows with val columns empty, one val row per epoch; epoch 1's
# validation was logged twice (a resumed run), the later value wins
METRICS = """\
epoch,step,train/loss,val/pdms,val/dac
0,49,0.50,,
0,99,,0.60,0.90
1,149,0.40,,
1,199,,0.70,0.95
1,199,,0.72,0.96
2,299,,0.80,0.97
"""


@pytest.fixture
def run_dir(tmp_path):
    d = tmp_path / "version_0"
    d.mkdir()
    (d / "metrics.csv").write_text(METRICS)
    return d


def test_read_curve_keeps_the_logged_points_in_step_order(run_dir):
    c = read_curve(run_dir, "val/pdms")
    assert c.epoch.tolist() == [0, 1, 2] and c.step.tolist() == [99, 199, 299]
    np.testing.assert_allclose(c.value, [0.60, 0.72, 0.80])
    assert read_curve(run_dir / "metrics.csv", "train/loss").step.tolist() == [49, 149]


def test_curves_markdown_aligns_runs_by_epoch_and_step(run_dir):
    table = curves_markdown({"pdms": read_curve(run_dir, "val/pdms"), "loss": read_curve(run_dir, "train/loss")}, 100)
    lines = table.strip().splitlines()
    assert lines[0] == "| epoch | step | pdms | loss |"
    assert lines[2] == "| 1 | 49 |  | 50.00 |"
    assert lines[3] == "| 1 | 99 | 60.00 |  |"
    assert lines[-1] == "| 3 | 299 | 80.00 |  |"


def test_read_curve_errors_name_the_file_and_the_columns(tmp_path, run_dir):
    with pytest.raises(ValueError, match=r"no metric 'val/ttc' \(it has: train/loss, val/pdms, val/dac\)"):
        read_curve(run_dir, "val/ttc")
    with pytest.raises(FileNotFoundError, match="missing"):
        read_curve(tmp_path / "missing", "val/pdms")
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="other.csv: not a Lightning metrics.csv"):
        read_curve(tmp_path / "other.csv", "a")
    (tmp_path / "empty.csv").write_text("epoch,step,val/pdms\n0,10,\n")
    with pytest.raises(ValueError, match="holds no values yet"):
        read_curve(tmp_path / "empty.csv", "val/pdms")
    (tmp_path / "bad.csv").write_text("epoch,step,val/pdms\n0,10,abc\n")
    with pytest.raises(ValueError, match="bad.csv, line 2"):
        read_curve(tmp_path / "bad.csv", "val/pdms")


def test_plot_lines_draws_each_series_through_its_points():
    img = viz.plot_lines(
        {"a": ([1, 2, 3], [0.0, 5.0, 10.0]), "b": ([1, 3], [10.0, np.nan])}, title="t", xlabel="x", ylabel="y"
    )
    assert img.shape == (420, 640, 3) and img.dtype == np.uint8
    a_colour, b_colour = viz.PALETTE[0], viz.PALETTE[1]

    # default axes: x 1..3 padded 3 %, y padded 5 % around 0..10; box = 70..620 x 40..365
    def pixel(x, y):
        u = 70 + (x - 0.94) / 2.12 * (620 - 70)
        v = 365 - (y + 0.5) / 11 * (365 - 40)
        return img[int(round(v)), int(round(u))]

    assert tuple(pixel(2, 5.0)) == a_colour  # a's middle marker
    assert tuple(pixel(1.5, 2.5)) == a_colour  # on a's line between markers
    assert tuple(pixel(1, 10.0)) == b_colour  # b's only finite point
    with pytest.raises(ValueError, match="differ in length"):
        viz.plot_lines({"a": ([1, 2], [1.0])}, title="t", xlabel="x", ylabel="y")


def test_feax_curves_writes_plot_and_table(tmp_path, run_dir, capsys):
    out, table = tmp_path / "figs" / "curve.png", tmp_path / "curve.md"
    args = ["curves", str(run_dir), "--names", "run", "--percent", "--out", str(out), "--table", str(table)]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert "| 3 | 299 | 80.00 |" in printed and table.read_text() in printed
    assert cv2.imread(str(out)).shape == (420, 640, 3)
    assert not list(out.parent.glob(".*.tmp"))
    assert main(["curves", str(run_dir), "--metric", "val/pdms", "val/dac", "--x", "step", "--out", str(out)]) == 0
    assert "| epoch | step | val/pdms | val/dac |" in capsys.readouterr().out


def test_feax_curves_bad_input_is_a_clean_error(tmp_path, run_dir, capsys):
    assert main(["curves", str(run_dir), "--metric", "val/nope", "--out", str(tmp_path / "x.png")]) == 1
    assert "no metric 'val/nope'" in capsys.readouterr().err
    assert main(["curves", str(run_dir), "--names", "a", "b"]) == 1
    assert "2 names for 1 runs" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
