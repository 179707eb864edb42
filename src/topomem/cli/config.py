"""`--config FILE`: a command's options and the memory's parameters from a JSON or YAML file,
read as untrusted input (topomem.io.untrusted).

The file is a mapping. Its keys are the command's option names (`odometry_noise` or
`odometry-noise`, for `--odometry-noise`) and, for the commands that learn a memory (demo, map,
lifelong), the `MemoryParams` names, either at the top level or under a `params` key. A file that
holds `params` beside `version` is a run's metrics.json: only its `params` are read. An option
given on the command line wins over the file. Unknown keys, values of the wrong type and the
memory parameters' own faults are a one-line error naming the key (exit 2).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from topomem.cli.common import fail
from topomem.params import MemoryParams

_PARAM_NAMES = frozenset(f.name for f in dataclasses.fields(MemoryParams))


def apply_config(o, command: str, params_mode: str | None, declared) -> None:
    """Fill `o` from `o.config`: the options not on the command line, and `o.memory_params`
    (MemoryParams; `o.params_given` says whether the file set any). `params_mode` "params": the
    command learns a memory and takes its parameters; None: memory parameters are an error.
    `declared`: the command's inspect.Parameters (topomem.cli.options)."""
    o.memory_params, o.params_given, o.from_config_ = MemoryParams(), False, set()
    path = o.config
    if path is None:
        return
    data = read_config(path)
    import typer.models

    options, flags = {}, {}  # by key (the flag's name, or the Python name), and each one's flag
    for p in declared:
        if isinstance(p.default, typer.models.OptionInfo) and p.name != "config":
            flag = next((d for d in (p.default.param_decls or ()) if d.startswith("--")), "--" + p.name.replace("_", "-"))
            flags[p.name] = flag
            options[flag[2:].replace("-", "_")] = options[p.name] = p
    on_line = o.on_command_line()
    memory: dict = {}
    if "params" in data and "version" in data:  # a run's metrics.json given back: its parameters
        data = {"params": data["params"]}
    for key, value in data.items():
        name = key.removeprefix("--").replace("-", "_")
        if key == "params" or key in _PARAM_NAMES:
            if params_mode is None:
                fail(f"bad config {path}: {key!r} is a memory parameter; {command} takes the memory parameters "
                     f"{'of the map' if command in ('eval', 'navigate') else 'of its own'}, not from --config")
            if key == "params":
                if not isinstance(value, dict):
                    fail(f"bad config {path}: expected a mapping of parameter names to values under params, got "
                         f"{type(value).__name__}")
                clash = sorted(set(value) & set(memory))
                if clash:
                    fail(f"bad config {path}: {clash[0]} given both at the top level and under params")
                memory.update(value)
            else:
                if key in memory:
                    fail(f"bad config {path}: {key} given both at the top level and under params")
                memory[key] = value
            continue
        if name not in options:
            known = ", ".join(sorted(f[2:] for f in flags.values()))
            from topomem.io.untrusted import show

            fail(f"bad config {path}: unknown key {show(key)} (the options of {command}: {known}"
                 + ("; and memory parameters" if params_mode else "") + ")")
        p = options[name]
        if p.name in on_line:
            continue  # the command line wins
        setattr(o, p.name, _value(path, key, value, p, flags[p.name]))
        o.from_config_.add(p.name)
    if memory:
        try:
            params = MemoryParams.from_dict(memory)
            params.validate()
        except (ValueError, TypeError) as e:
            fail(f"bad config {path}: {e}")
        o.memory_params, o.params_given = params, True


def read_config(path: Path) -> dict:
    """The file's mapping (size, depth, aliases and key types bounded), or a one-line error."""
    from topomem.io.untrusted import load_tree

    if not path.is_file():
        fail(f"config file not found: {path}")
    try:
        data = load_tree(path, "config")
    except (ValueError, FileNotFoundError) as e:
        fail(f"bad config {path}: {str(e).removeprefix(str(path) + ': ')}")
    if not isinstance(data, dict):
        fail(f"bad config {path}: expected a mapping of option and parameter names to values, got "
             f"{type(data).__name__}")
    return data


def _value(path: Path, key: str, value, option, flag: str):
    """`value` for `option` (an inspect.Parameter with a typer Option as default), of the option's
    own type (no quiet conversions: "3" is not 3)."""
    import typing

    from topomem.io.untrusted import show

    kind, args = option.annotation, typing.get_args(option.annotation)
    if type(None) in args:  # Optional[X]
        kind = next(a for a in args if a is not type(None))
        if value is None:
            return None
    if value is None:
        fail(f"bad config {path}: {key} ({flag}) cannot be null")
    if kind is bool:
        ok, what = isinstance(value, bool), "true or false"
    elif kind is int:
        ok, what = isinstance(value, int) and not isinstance(value, bool), "an integer"
    elif kind is float:
        ok, what = isinstance(value, (int, float)) and not isinstance(value, bool) and not math.isnan(value), "a number"
        value = float(value) if ok else value
    else:
        ok, what = isinstance(value, str), "text"
    if not ok:
        fail(f"bad config {path}: {key} ({flag}) must be {what}, got {show(value)}")
    return Path(value) if kind is Path else value
