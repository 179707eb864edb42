"""Keyed map signatures (optional): who wrote a map, not just whether it is whole.

A map's checksum (SHA-256 over its meta and arrays) finds damage, but anyone can recompute it
after an edit. With a key -- `TOPOMEM_MAP_KEY` in the environment, `topomem --key KEY ...`, or
`Memory.save(path, key=...)` / `Memory.load(path, key=...)` -- save also writes
`signature` = HMAC-SHA256(key, checksum) into the meta table, and load refuses a map whose
signature is missing or does not match. Without a key, signatures are neither written nor checked.
"""

from __future__ import annotations

import hashlib
import hmac
import os

ENV = "TOPOMEM_MAP_KEY"
_default: str | None = None  # set by the command line's --key


def set_default_key(key: str | None) -> None:
    global _default
    _default = key or None


def map_key(key: str | bytes | None = None) -> bytes | None:
    """The key in force: the one given, else --key, else TOPOMEM_MAP_KEY; None for none."""
    k = key if key is not None else (_default if _default is not None else os.environ.get(ENV))
    if k is None or k == "" or k == b"":
        return None
    return k if isinstance(k, bytes) else k.encode("utf-8")


def sign(checksum: str, key: bytes) -> str:
    return hmac.new(key, checksum.encode("ascii"), hashlib.sha256).hexdigest()


def verify(signature, checksum: str, key: bytes) -> bool:
    return isinstance(signature, str) and hmac.compare_digest(signature, sign(checksum, key))
