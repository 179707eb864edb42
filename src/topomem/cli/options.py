"""The commands' options, declared once, and the `command` decorator that gives a command its
options without a Python parameter per option.

A command's body takes one `Options` (the values by option name, and `ctx`); `command(app,
name, *params)` builds the typer signature from the `inspect.Parameter`s given here, so every
option keeps its name, default and help text. `--config FILE` (where a command takes it) fills
the options not given on the command line from a JSON or YAML file (topomem.cli.config).
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Callable, Optional

import typer

_P = inspect.Parameter


def param(name: str, annotation, default) -> inspect.Parameter:
    """One command parameter: `name` is the Python name (typer's option name unless the
    Option/Argument names its own)."""
    return _P(name, _P.POSITIONAL_OR_KEYWORD, default=default, annotation=annotation)


class Options:
    """A command's values by name (`o.out`), with the click context as `o.ctx`."""

    def __init__(self, ctx: typer.Context, values: dict):
        self.ctx = ctx
        self.__dict__.update(values)

    def on_command_line(self) -> set[str]:
        """The options the user gave on the command line (not left at their defaults)."""
        # (compared by name: typer may carry its own copy of click's ParameterSource)
        return {name for name in self.ctx.params
                if getattr(self.ctx.get_parameter_source(name), "name", "DEFAULT") not in ("DEFAULT", "DEFAULT_MAP")}

    def given(self) -> set[str]:
        """The options the user gave, on the command line or in --config."""
        return self.on_command_line() | set(getattr(self, "from_config_", ()))


def command(app: typer.Typer, name: str | None, *params: inspect.Parameter,
            config: str | None = None) -> Callable:
    """Register `body(o: Options)` as the command `name` with `params`. `config`: what a
    `params:` section of --config means for this command (None: none allowed), see
    topomem.cli.config."""

    def register(body: Callable) -> Callable:
        ctx_param = _P("ctx", _P.POSITIONAL_OR_KEYWORD, annotation=typer.Context)

        def callback(**values):
            from topomem.cli.config import apply_config

            ctx = values.pop("ctx")
            o = Options(ctx, values)
            if "config" in values:
                apply_config(o, (name or body.__name__).replace("_", "-"), config, params)
            return body(o)

        callback.__signature__ = inspect.Signature([ctx_param, *params])
        callback.__doc__ = body.__doc__
        callback.__name__ = body.__name__
        app.command(name)(callback)
        return body

    return register


# ------------------------------------------------------------------ options several commands share
def CONFIG(what: str = "JSON or YAML file of command options and memory parameters (docs/cli.md)"):
    return param("config", Optional[Path], typer.Option(None, metavar="FILE", help=what))


# bag topics, shared by map and eval
BAG = [
    param("odom_topic", Optional[str], typer.Option(None, help="bag topic of nav_msgs/Odometry (default: the first)")),
    param("image_topic", Optional[str], typer.Option(None, help="bag topic of sensor_msgs/Image or CompressedImage")),
    param("scan_topic", Optional[str], typer.Option(None, help="bag topic of sensor_msgs/LaserScan")),
    param("label_topic", Optional[str], typer.Option(None, help="bag topic of std_msgs/String place labels")),
    param("odom_frame", Optional[str], typer.Option(None, metavar="FRAME", help="odometry from /tf: the odom frame "
                                                    "(default: found on /tf)")),
    param("base_frame", Optional[str], typer.Option(None, metavar="FRAME", help="odometry from /tf: the robot's base "
                                                    "frame (default: found)")),
    param("truth", Optional[str], typer.Option(None, metavar="TOPIC|FILE.tum", help="ground truth for the scores: a "
                                               "bag's pose or odometry topic, or a TUM file (scoring only, never fed "
                                               "to the memory)")),
    param("odometry", str, typer.Option("recorded", metavar="recorded|wheel", help="recorded: the pose is trusted "
                                        "(the paper's protocol); wheel: it is the robot's drifting odometry, "
                                        "corrected by the localizer")),
]
RRD = param("rrd", Optional[str], typer.Option(None, metavar="FILE.rrd", help="record the run for the rerun viewer "
                                               "(needs the view extra)"))
VIEW = param("view", bool, typer.Option(False, "--view", help="stream the run live to a rerun viewer (spawned, "
                                       "or the one running; $TOPOMEM_VIEWER: its address); needs the view extra"))
FORCE = param("force", bool, typer.Option(False, "--force", help="replace a map.db already in --out"))
CAMERA = param("camera", str, typer.Option("easy", "--camera", help="simulated camera: easy, hard (rooms of a type "
                                           "alike, people, exposure drift, blur) or blind (one fixed image); "
                                           "docs/vision.md"))
SENSORS = param("sensors", Optional[str], typer.Option(None, "--sensors", help="camera or camera+laser: what reaches "
                                                       "the memory (camera: no scan odometry, no laser field, no "
                                                       "laser features; default: what the source has)"))


def seed(default: int, what: str) -> inspect.Parameter:
    return param("seed", int, typer.Option(default, help=what))


def json_flag(what: str) -> inspect.Parameter:
    return param("as_json", bool, typer.Option(False, "--json", help=what))
