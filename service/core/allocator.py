"""glibc's allocator, tuned for a server that builds and drops frame-sized buffers on several threads.

With glibc's defaults the server hands each frame's freed buffers (decoded image, composite, label
maps, encoded outputs: ~17 MB for a 1280×960 frame) back to the OS and faults them in again on the
next frame. Measured on ``fishdreamer serve`` with the embedded default, gRPC at c = 1, 1280×960
frames, the server's /proc counters over 24 frames: 4,100-4,400 minor page faults and 10-15 ms of
system CPU per frame with glibc's defaults; 40-190 faults and 1-2 ms when the arenas keep freed
memory (trim threshold 128 MiB) and serve buffers up to 32 MiB (mmap threshold), for 20-50 MiB
more resident memory. The same stages in one thread (``bench/bench_service.py``'s in-process pass)
fault 0 times per frame either way: glibc's adaptive mmap threshold settles there, not across threads.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform

log = logging.getLogger(__name__)

MIB = 1024 * 1024
M_TRIM_THRESHOLD = -1  # <malloc.h>
M_MMAP_THRESHOLD = -3
MMAP_THRESHOLD_BYTES = 32 * MIB  # glibc's ceiling for it on 64-bit: frame buffers come from the arenas


def keep_freed_memory(trim_threshold_mib: int) -> str:
    """Let glibc's arenas keep up to ``trim_threshold_mib`` of freed memory; 0 leaves glibc's defaults.

    Returns what was done, for the start-up log.
    """
    if trim_threshold_mib <= 0:
        return "glibc's defaults (malloc_trim_threshold_mib = 0)"
    if platform.libc_ver()[0] != "glibc":
        return "left as it is (not glibc)"
    libc = ctypes.CDLL(ctypes.util.find_library("c"))
    refused = [
        name
        for name, option, value in (
            ("M_MMAP_THRESHOLD", M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES),
            ("M_TRIM_THRESHOLD", M_TRIM_THRESHOLD, trim_threshold_mib * MIB),
        )
        if libc.mallopt(option, value) != 1  # 1 = applied; a refused option keeps glibc's default
    ]
    if refused:
        log.warning("glibc refused %s; frames may page-fault their buffers in again", ", ".join(refused))
        return f"glibc's defaults for {', '.join(refused)} (mallopt refused)"
    return f"glibc arenas keep up to {trim_threshold_mib} MiB freed, buffers up to 32 MiB from them"
