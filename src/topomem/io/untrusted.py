"""Reading a user's JSON or YAML file (a `--config`, a `--behaviours` table) as untrusted input.

`load_tree(path, what)` reads at most MAX_FILE_BYTES, parses JSON (a `.json` suffix) or YAML
(anything else) without YAML aliases (a 600-byte "billion laughs" file grew to gigabytes through
them) and with nesting bounded by MAX_DEPTH, then checks the tree: every mapping key a string, at
most MAX_NODES values in all. Any fault is a ValueError naming the file and the fault; `show(v)`
describes an untrusted value in a message without echoing more than a few characters of it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

MAX_FILE_BYTES = 1 << 20  # 1 MiB: a parameter file or behaviour table is a few hundred bytes
MAX_DEPTH = 32
MAX_NODES = 100_000
SHOWN_CHARS = 40


def show(v) -> str:
    """A short description of an untrusted value for an error message."""
    if v is None or isinstance(v, bool):
        return str(v).lower() if isinstance(v, bool) else "null"
    if isinstance(v, int):
        return str(v) if abs(v) < 10**15 else "a very large integer"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("NaN" if math.isnan(v) else "infinity")
    if isinstance(v, str):
        return repr(v) if len(v) <= SHOWN_CHARS else repr(v[:SHOWN_CHARS]) + f"... ({len(v)} characters)"
    if isinstance(v, (list, tuple)):
        return f"a list of {len(v)}"
    if isinstance(v, dict):
        return f"a mapping of {len(v)}"
    return f"a {type(v).__name__}"


def _loader():
    import yaml

    class NoAliasLoader(yaml.SafeLoader):
        """Safe YAML without aliases (`*name`, merges) and with bounded nesting."""

        depth = 0

        def compose_node(self, parent, index):
            if self.check_event(yaml.AliasEvent):
                mark = self.peek_event().start_mark
                raise yaml.composer.ComposerError(None, None, "aliases (*name) are not allowed", mark)
            self.depth += 1
            try:
                if self.depth > MAX_DEPTH:
                    raise yaml.composer.ComposerError(None, None, f"nested deeper than {MAX_DEPTH} levels",
                                                      self.peek_event().start_mark)
                return super().compose_node(parent, index)
            finally:
                self.depth -= 1

    return NoAliasLoader


def check_tree(data, where: str) -> None:
    """Mapping keys are strings, nesting at most MAX_DEPTH, at most MAX_NODES values."""
    stack, n = [(data, 1)], 0
    while stack:
        v, depth = stack.pop()
        n += 1
        if n > MAX_NODES:
            raise ValueError(f"{where}: holds more than {MAX_NODES} values")
        if depth > MAX_DEPTH:
            raise ValueError(f"{where}: nested deeper than {MAX_DEPTH} levels")
        if isinstance(v, dict):
            for k, x in v.items():
                if not isinstance(k, str):
                    raise ValueError(f"{where}: a key is {show(k)}, not a name (keys must be text)")
                stack.append((x, depth + 1))
        elif isinstance(v, list):
            stack.extend((x, depth + 1) for x in v)
        elif not (v is None or isinstance(v, (bool, int, float, str))):
            raise ValueError(f"{where}: holds a value of type {type(v).__name__} (dates, sets and the like are not parameters)")


def load_tree(path: str | Path, what: str):
    """The checked content of a user's JSON or YAML file. FileNotFoundError if it is missing,
    ValueError naming the file for everything else."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    kind = "JSON" if path.suffix == ".json" else "YAML"
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise ValueError(f"{path}: cannot read it: {e.strerror or e}") from None
    if len(raw) > MAX_FILE_BYTES:
        raise ValueError(f"{path}: larger than {MAX_FILE_BYTES} bytes; a {what} is a small file")
    try:
        text = raw.decode("utf-8")
        if kind == "JSON":
            data = json.loads(text)
        else:
            data = yaml.load(text, Loader=_loader())  # noqa: S506 - a SafeLoader subclass
    except RecursionError:
        raise ValueError(f"{path}: not valid {kind}: nested too deeply") from None
    except (ValueError, yaml.YAMLError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid {kind}: {' '.join(str(e).split())[:300]}") from None
    check_tree(data, str(path))
    return data
