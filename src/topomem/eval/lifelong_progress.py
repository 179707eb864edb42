"""Progress within a lifelong lap (`topomem lifelong`): a rich progress bar of the frames of the lap
being run, redrawn per frame, beside the one line per lap the command prints."""

from __future__ import annotations

from contextlib import contextmanager
from typing import Callable, Iterator

from rich.console import Console
from rich.progress import Progress

LapCallbacks = tuple[Callable[[int, int], None] | None, Callable[[int], None] | None]


@contextmanager
def lap_progress(console: Console, show: bool = True) -> Iterator[LapCallbacks]:
    """(on_lap_start, on_frame) for `Lifelong.run`, drawing the lap's frames on `console` for the
    block; (None, None) and nothing drawn when not `show` (-q, --json)."""
    if not show:
        yield None, None
        return
    with Progress(console=console, transient=True) as bar:
        state = {"task": None, "first": 0}

        def start(lap: int, n_frames: int) -> None:
            if state["task"] is not None:
                bar.remove_task(state["task"])
            state["task"] = bar.add_task(f"lap {lap}", total=n_frames)
            state["first"] = None

        def frame(done: int) -> None:
            if state["task"] is None:
                return
            if state["first"] is None:  # frames done before this lap
                state["first"] = done - 1
            bar.update(state["task"], completed=done - state["first"])

        yield start, frame
