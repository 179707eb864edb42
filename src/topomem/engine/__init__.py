"""The compiled engine: numba kernels of a layer's step and replay, slot arrays (edges, directed rows, sparse label counts), threads and locks.

May import numpy, numba and topomem.slam.geometry; never the model, the memory or anything above.
"""

BOX_GROUP = 16
"""Blocks of four slots per box group: the compiled pass tests a group's box (64 slots) before its blocks'."""
