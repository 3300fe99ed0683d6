"""Experiential memory: the on-disk store of past experiences, filters, the sampler.

``ExperientialMemory`` (``store.py``) is the embedded store; ``Filter`` / ``scenario_filter``
(``filters.py``) compile metadata constraints and the paper's scenarios A/D/H/O to candidate
masks; ``Sampler`` (``sampler.py``) embeds a live frame and picks k examples with exact MMR;
``importers.py`` turns TPV datasets, recorded episodes, videos and human traversals into
records; ``qdrant.py`` is the same interface over a Qdrant server for memories beyond one
machine. Names load lazily.
"""

from __future__ import annotations

from select2plan._lazy import lazy_attributes

_LAZY = {
    "COLUMNS": "store",
    "SCHEMA_VERSION": "store",
    "SETTINGS": "store",
    "SOURCES": "store",
    "EmbedderInfo": "store",
    "EmbedderMismatchError": "store",
    "ExperientialMemory": "store",
    "MemorySchemaError": "store",
    "MemoryStoreError": "store",
    "Record": "store",
    "RecordError": "store",
    "StoredRecord": "store",
    "SCENARIOS": "filters",
    "Filter": "filters",
    "QueryContext": "filters",
    "scenario_filter": "filters",
    "Retrieved": "sampler",
    "Sampler": "sampler",
    "contact_sheet": "sampler",
    "Compass": "episodic",
    "EpisodicMemory": "episodic",
    "wrap_degrees": "episodic",
    "QdrantMemory": "qdrant",
    "export_to_qdrant": "qdrant",
}

__all__ = sorted(_LAZY)

__getattr__, __dir__ = lazy_attributes(__name__, _LAZY, globals())
