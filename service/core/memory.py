"""What requests may hold in memory: accounts with a byte budget, and a request's footprint by its pixels.

Two accounts bound the memory requests can take, whatever their size or speed:

- the **body buffer**: bytes of HTTP bodies received before admission (a slow upload holds only
  what it has sent, never an inference slot);
- **request memory**: each admitted request's working set, charged at admission from the pixel
  count its image header declares (so ``max_queue`` frames of 4096×4096 cannot be admitted where
  ``max_queue`` frames of 640×480 fit), held until its answer is built *and* its last stage has
  stopped running.

A charge that does not fit is refused at once (429 / RESOURCE_EXHAUSTED), never queued.
"""

from __future__ import annotations

import io
import math

from PIL import Image

MIB = 1024 * 1024

# A request's working set beyond its encoded bytes, per input pixel and per model-canvas pixel, measured
# through every stage under tracemalloc plus Pillow's untraced decode buffer (bench/bench_soak.py prints
# the fit for 640×480, 1920×1080 and 4096×4096 inputs); rounded up.
BYTES_PER_INPUT_PIXEL = 40
BYTES_PER_CANVAS_PIXEL = 128


class MemoryAccount:
    """Bytes charged against a budget; :meth:`try_charge` refuses what does not fit."""

    def __init__(self, name: str, budget_bytes: int) -> None:
        self.name = name
        self.budget_bytes = budget_bytes
        self.held_bytes = 0
        self.peak_bytes = 0

    def try_charge(self, nbytes: int) -> bool:
        if self.held_bytes + nbytes > self.budget_bytes:
            return False
        self.held_bytes += nbytes
        self.peak_bytes = max(self.peak_bytes, self.held_bytes)
        return True

    def release(self, nbytes: int) -> None:
        self.held_bytes -= nbytes

    def free_mib(self) -> float:
        return (self.budget_bytes - self.held_bytes) / MIB


def declared_pixels(data: bytes | None) -> int:
    """W×H from an image header (nothing decoded); 0 when there is none or it is unreadable (decoding
    then refuses it with the reason)."""
    if not data:
        return 0
    try:
        with Image.open(io.BytesIO(data)) as image:
            width, height = image.size
    except Exception:
        return 0
    return width * height


def request_footprint(encoded_bytes: int, input_pixels: int, model_size: int) -> int:
    """Bytes one request holds at its largest: its encoded inputs, the input-size arrays of every stage
    (decoded image, completion, label maps, PNGs) and the model-size canvas, input and outputs."""
    return encoded_bytes + BYTES_PER_INPUT_PIXEL * input_pixels + BYTES_PER_CANVAS_PIXEL * model_size * model_size


def mib(nbytes: float) -> str:
    return f"{nbytes / MIB:.0f} MiB" if nbytes >= 10 * MIB else f"{math.ceil(nbytes / 1024)} KiB"
