"""The `topomem` command line: demo, map, eval, info, export, plot, navigate, navigate-bench,
lifelong, bench.

The commands live in modules by group (mapping: demo, map, eval; maps: info, export, plot,
navigate; navbench; lifelong; bench), their options in topomem.cli.options, `--config` in
topomem.cli.config, the shared checks and the output folder in topomem.cli.common; this module
holds `app` (the console script `topomem = "topomem.cli:app"`) and the global options.
"""

from __future__ import annotations

import logging
import sys
from typing import Optional

import typer

from topomem import __version__
from topomem.cli import bench as _bench_cmds
from topomem.cli import lifelong as _lifelong_cmds
from topomem.cli import mapping as _mapping_cmds
from topomem.cli import maps as _maps_cmds
from topomem.cli import navbench as _navbench_cmds
from topomem.cli.common import console, stdout

app = typer.Typer(add_completion=False, help="topomem: a lifelong topological memory for mobile robots.",
                  rich_markup_mode=None,
                  no_args_is_help=True)
log = logging.getLogger("topomem")

__all__ = ["app", "console", "stdout", "main"]


def _help_metavariables() -> None:
    """Help with SOURCE-style metavariables (an option's metavar, else its name in capitals) and
    flags without a value placeholder, instead of typer's `<str>` / `<bool>` type names."""
    from typer import core

    arg, opt = getattr(core, "TyperArgument", None), getattr(core, "TyperOption", None)
    if arg is None or opt is None or not hasattr(opt, "display_type_rich"):
        return
    arg.display_type_rich = lambda self, ctx: None
    arg.display_name_raw = property(lambda self: self.metavar or (self.name or "").upper())
    arg._usage_display_name = lambda self: (self.display_name_raw if self.required else f"[{self.display_name_raw}]") \
        + ("..." if self.nargs != 1 else "")

    def option_type(self, ctx):
        if self.metavar is not None:
            return self.metavar
        if self.is_flag or self.count:
            return None
        return (self.name or "").upper()

    opt.display_type_rich = option_type


_help_metavariables()


def _version(value: bool) -> None:
    if value:
        stdout.print(f"topomem {__version__}")
        raise typer.Exit()


@app.callback()
def _global(ctx: typer.Context,
            version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                         help="print the version and exit"),
            verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="more messages (-vv: debugging)"),
            quiet: bool = typer.Option(False, "--quiet", "-q", help="errors only"),
            key: Optional[str] = typer.Option(None, "--key", help="sign the maps written and refuse maps not "
                                              "signed with this key (default: $TOPOMEM_MAP_KEY; none: no signatures)")) -> None:
    """topomem: a lifelong topological memory for mobile robots."""
    from topomem.io.signing import set_default_key

    level = logging.ERROR if quiet else (logging.WARNING, logging.INFO, logging.DEBUG)[min(verbose, 2)]
    logger = logging.getLogger("topomem")
    logger.setLevel(level)
    if not any(getattr(h, "topomem_cli", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(message)s"))
        handler.topomem_cli = True
        logger.addHandler(handler)
    for h in logger.handlers:
        if getattr(h, "topomem_cli", False):
            h.stream = sys.stderr  # the stream of this invocation (a test runner swaps it)
    set_default_key(key)
    ctx.call_on_close(lambda: set_default_key(None))  # for this command only (several may run in one process)


# the commands, in the order `topomem --help` lists them
_mapping_cmds.register(app)
_maps_cmds.register(app)
_navbench_cmds.register(app)
_lifelong_cmds.register(app)
_bench_cmds.register(app)


def main() -> None:  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(app())
