"""Readers: every source yields the same Frame records (topomem.model.frame.Frame)."""

from topomem.io.datasets.sources import Source, open_source

__all__ = ["Source", "open_source"]
