"""topomem: a lifelong topological memory for mobile robots (EPMN places + SMN regions)."""

__version__ = "0.1.0"

from topomem.memory import CompiledPaths, Estimate, Memory  # noqa: E402
from topomem.params import LayerParams, MemoryParams  # noqa: E402
from topomem.io.store import MapFileError  # noqa: E402

__all__ = ["Memory", "CompiledPaths", "Estimate", "MemoryParams", "LayerParams", "MapFileError", "__version__"]
