"""select2plan: training-free robot planning with off-the-shelf VLMs (Select2Plan).

The public API. ``import select2plan`` loads only numpy and the native core: heavy optional
back-ends (torch, transformers, ultralytics, segment-anything, google-genai, qdrant-client,
ai2thor) are imported lazily by the components that need them.
"""

from select2plan._core import MemoryIndex, __version__, mmr

__all__ = ["MemoryIndex", "__version__", "mmr"]
