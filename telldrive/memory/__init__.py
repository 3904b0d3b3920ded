"""The Memory Repository: past scenes as vectors in SQLite, an in-RAM cosine index, lessons.

``MemoryStore(StoreConfig(db_path=...)).open()`` holds a memory in-process; the memory service
(``services/memory``) serves the same store over HTTP, and ``telldrive.memory_client`` speaks to
that service.
"""

from telldrive.memory.config import StoreConfig
from telldrive.memory.store import InvalidInput, MemoryStore, NotFound

__all__ = ["InvalidInput", "MemoryStore", "NotFound", "StoreConfig"]
