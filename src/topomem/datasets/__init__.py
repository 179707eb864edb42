"""Readers: every source yields the same Frame records (topomem.frame.Frame)."""

from .sources import Source, open_source

__all__ = ["Source", "open_source"]
