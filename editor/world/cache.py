"""A memory budget for panoramas loaded on demand (pure Python).

Views `touch` the images they show; when the loaded total passes the budget,
the least recently used images that can be read back from the world file are
released. Images that exist only in memory are never dropped.
"""

from __future__ import annotations

from collections import OrderedDict

from .model import ImageRef


class ImageBudget:
    def __init__(self, max_bytes: int = 1536 * 2**20):
        self.max_bytes = max_bytes
        self._recent: OrderedDict[int, ImageRef] = OrderedDict()

    def touch(self, ref: ImageRef) -> None:
        self._recent[id(ref)] = ref
        self._recent.move_to_end(id(ref))
        self._trim()

    def loaded_bytes(self) -> int:
        return sum(r.nbytes for r in self._recent.values())

    def _trim(self) -> None:
        total = self.loaded_bytes()
        for key, ref in list(self._recent.items())[:-1]:  # never the one just touched
            if total <= self.max_bytes:
                break
            size = ref.nbytes
            if ref.release():
                total -= size
                del self._recent[key]
            elif not ref.loaded:
                del self._recent[key]

    def clear(self) -> None:
        self._recent.clear()
