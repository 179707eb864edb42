"""The figures a roboticist reads at a glance: map.png's panels fill the figure (no blank
band), route.png draws the walls the robot's laser saw and has a legend beside the map."""

import numpy as np
from PIL import Image
from typer.testing import CliRunner

from test_cli_errors import write_carmen
from topomem.cli import app

runner = CliRunner()


def blank_share(png) -> tuple[float, float]:
    """The share of the image's rows and of its columns that are all background."""
    a = np.asarray(Image.open(png).convert("L"), float)
    white = a > 250
    return float(white.all(axis=1).mean()), float(white.all(axis=0).mean())


def test_map_and_route_figures_fill_the_figure_and_show_walls(tmp_path):
    log = write_carmen(tmp_path / "run.log", n=60)
    assert runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o")]).exit_code == 0
    rows, cols = blank_share(tmp_path / "o" / "figures" / "map.png")
    assert rows < 0.3 and cols < 0.3, (rows, cols)  # (the three panels in a row left two thirds blank)
    r = runner.invoke(app, ["navigate", str(tmp_path / "o" / "map.db"), "--to", "node:5", "--from", "node:0",
                            "--out", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    rows, cols = blank_share(tmp_path / "r" / "route.png")
    assert rows < 0.3 and cols < 0.3, (rows, cols)
    from topomem.memory import Memory

    assert len(Memory.load(tmp_path / "o" / "map.db").field_) > 0  # there are laser hits to draw


def test_the_path_panel_says_what_the_path_is(tmp_path, monkeypatch):
    import topomem.eval.plots as plots

    said = []
    real = plots.plot_path
    monkeypatch.setattr(plots, "plot_path", lambda ax, path, world=None, what="path": (said.append(what),
                                                                                      real(ax, path, world, what)))
    log = write_carmen(tmp_path / "run.log", n=30)
    assert runner.invoke(app, ["map", str(log), "--out", str(tmp_path / "o")]).exit_code == 0
    assert said == ["true path (ground truth)"]  # a CARMEN log's corrected poses
    assert runner.invoke(app, ["plot", str(tmp_path / "o" / "map.db"), "--out", str(tmp_path / "p")]).exit_code == 0
    assert said[-1] == "the places in the order they were made"
