"""Known FoV circles per camera, so a stream of frames from one fisheye lens is detected once.

A fisheye's circle is fixed by its lens and mounting, so later frames of the same camera reuse the
first frame's detection. An entry belongs to one frame size: a frame of another size (the camera was
reconfigured, or the id was reused) is a miss that replaces it, so a circle never outlives a change
of frame size. The cache is bounded (least recently used entries go first) and thread-safe.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable

from model.frame import FovCircle

DEFAULT_MAX_CAMERAS = 4096  # circles are tiny; the bound only stops unbounded id churn growing memory
_DETECTION_STRIPES = 64  # concurrent first frames of one camera wait for one detection (striped locks: bounded)


class FovCircleCache:
    def __init__(self, max_cameras: int = DEFAULT_MAX_CAMERAS) -> None:
        if max_cameras < 1:
            raise ValueError(f"max_cameras must be at least 1, got {max_cameras}")
        self.max_cameras = max_cameras
        self._entries: OrderedDict[Hashable, tuple[tuple[int, int], FovCircle]] = OrderedDict()
        self._lock = threading.Lock()
        self._detecting = [threading.Lock() for _ in range(_DETECTION_STRIPES)]
        self.hits = 0
        self.misses = 0

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, camera: Hashable) -> bool:
        return camera in self._entries

    def get(self, camera: Hashable, width: int, height: int) -> FovCircle | None:
        """The circle known for ``camera`` at this frame size, else None (a stale size is dropped)."""
        with self._lock:
            entry = self._entries.get(camera)
            if entry is None:
                return None
            if entry[0] != (width, height):
                del self._entries[camera]
                return None
            self._entries.move_to_end(camera)
            return entry[1]

    def put(self, camera: Hashable, width: int, height: int, circle: FovCircle) -> None:
        with self._lock:
            self._entries[camera] = ((width, height), circle)
            self._entries.move_to_end(camera)
            while len(self._entries) > self.max_cameras:
                self._entries.popitem(last=False)

    def reset(self, camera: Hashable) -> bool:
        """Forget ``camera``'s circle (the lens was moved); False when none was known."""
        with self._lock:
            return self._entries.pop(camera, None) is not None

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def circle_for(
        self, camera: Hashable, width: int, height: int, detect: Callable[[], FovCircle]
    ) -> tuple[FovCircle, bool]:
        """(circle, whether it came from the cache) for a W×H frame of ``camera``; ``detect()`` on a miss.

        Concurrent first frames of a camera run one detection; the others wait for it and reuse it.
        Nothing is stored when ``detect`` raises (an unusable frame does not poison the camera's entry).
        """
        with self._detecting[hash(camera) % _DETECTION_STRIPES]:
            known = self.get(camera, width, height)
            if known is not None:
                self.hits += 1
                return known, True
            self.misses += 1
            circle = detect()
            self.put(camera, width, height, circle)
            return circle, False
