"""Progress within a lifelong lap (issue 27): `topomem lifelong` draws the frames of the lap being
run, not only a line per lap; -q and --json draw nothing."""

import io

import pytest
from rich.console import Console
from typer.testing import CliRunner

import topomem.cli as cli
import topomem.cli.lifelong as cli_lifelong
from topomem.eval.lifelong import Lifelong
from topomem.eval.lifelong_progress import lap_progress

WORLD = "sim:building:seed=7:rooms=4"
BAR = "\u2501"  # the bar's line character: drawn only by the progress bar, never by the lap lines


def terminal():
    buf = io.StringIO()
    return Console(file=buf, force_terminal=True, width=120, color_system=None), buf


def test_the_run_reports_each_lap_and_every_frame_in_it():
    starts, frames = [], []
    run = Lifelong(WORLD, laps=2, features="cheap", seed=1)
    result = run.run(on_lap_start=lambda lap, n: starts.append((lap, n)), on_frame=frames.append)
    assert [lap for lap, _ in starts] == [1, 2]
    assert sum(n for _, n in starts) == run.frames_ == len(frames)
    assert frames == list(range(1, run.frames_ + 1))  # every frame, in order, counted over the run
    assert len(result["laps"]) == 2


def test_lap_progress_draws_the_frames_of_each_lap():
    console, buf = terminal()
    with lap_progress(console) as (start, frame):
        start(1, 10)
        for k in range(1, 11):
            frame(k)
        start(2, 20)
        for k in range(11, 21):  # halfway through lap 2
            frame(k)
        console.print("between")  # the per-lap lines print above the bar
    text = buf.getvalue()
    assert "lap 1" in text and "lap 2" in text and BAR in text and "between" in text
    assert "50%" in text  # lap 2's 10 of 20 frames: counted per lap, not over the run


def test_lap_progress_off_draws_nothing():
    console, buf = terminal()
    with lap_progress(console, show=False) as callbacks:
        assert callbacks == (None, None)
    assert buf.getvalue() == ""


@pytest.mark.parametrize("before, after, drawn", [([], [], True), (["-q"], [], False), ([], ["--json"], False)])
def test_the_lifelong_command_shows_progress_within_a_lap(tmp_path, monkeypatch, before, after, drawn):
    console, buf = terminal()
    monkeypatch.setattr(cli_lifelong, "console", console)  # (the console the lifelong command prints on)
    r = CliRunner().invoke(cli.app, [*before, "lifelong", WORLD, "--laps", "1", "--features", "cheap",
                                     "--out", str(tmp_path / "run"), *after])
    assert r.exit_code == 0, r.output
    assert (BAR in buf.getvalue()) == drawn, buf.getvalue()[-500:]
    assert ("lap 1 (" in buf.getvalue()) == ("-q" not in before)  # -q: errors only, no line a lap either
