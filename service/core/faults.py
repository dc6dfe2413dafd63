"""Test-only fault injection around the model call: chosen batches raise or hang. Off by default.

Turned on only by the environment variable ``FISHDREAMER_FAULT_INJECTION`` (deliberately not a
setting or a CLI flag, so no configuration file can enable it by accident), for the fault tests of
a real server process. The value is a comma-separated list of ``ACTION@BATCH[:SECONDS]``:

    raise@2          the 2nd batch after warm-up raises (every frame in it fails with HTTP 500 / INTERNAL)
    hang@1:5         the 1st batch after warm-up sleeps 5 s before running (a stuck device)
    slowfinish@1:5   the 1st frame finished after warm-up sleeps 5 s in its finish stage (slow post-processing)

Batches (and finished frames) are counted from 1 after warm-up. The server logs a warning when injection is active.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

log = logging.getLogger(__name__)

ENV_VAR = "FISHDREAMER_FAULT_INJECTION"
RunBatch = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


class InjectedFault(RuntimeError):
    """The failure a ``raise`` fault produces, named so nobody mistakes it for a real one."""


@dataclass(frozen=True)
class Fault:
    action: Literal["raise", "hang", "slowfinish"]
    batch: int  # 1-based, counted after warm-up (slowfinish: the n-th frame finished)
    seconds: float = 0.0  # hang and slowfinish only


def parse_faults(spec: str) -> dict[tuple[str, int], Fault]:
    """``"raise@2,hang@3:5"`` → {("batch", 2): raise, ("batch", 3): hang 5 s}; ``ValueError`` on bad input."""
    faults: dict[tuple[str, int], Fault] = {}
    for item in filter(None, (part.strip() for part in spec.split(","))):
        action, _, rest = item.partition("@")
        batch_text, _, seconds_text = rest.partition(":")
        try:
            batch = int(batch_text)
            seconds = float(seconds_text) if seconds_text else 0.0
        except ValueError:
            batch, seconds = 0, 0.0
        timed = action in ("hang", "slowfinish")
        if action not in ("raise", "hang", "slowfinish") or batch < 1 or seconds < 0 or timed != bool(seconds_text):
            raise ValueError(
                f"{ENV_VAR}: {item!r} is not raise@BATCH, hang@BATCH:SECONDS or slowfinish@FRAME:SECONDS "
                "(counts from 1)"
            )
        faults[("finish" if action == "slowfinish" else "batch", batch)] = Fault(action, batch, seconds)  # type: ignore[arg-type]
    return faults


class FaultInjectingRuntime:
    """Wraps ``run_batch``; batches before :meth:`arm` (the warm-up) are never faulted."""

    def __init__(self, run_batch: RunBatch, faults: dict[tuple[str, int], Fault]) -> None:
        self._run_batch = run_batch
        self._faults = faults
        self._armed = False
        self._batches = 0
        self._finishes = 0
        self._lock = threading.Lock()

    def arm(self) -> None:
        with self._lock:
            self._armed, self._batches, self._finishes = True, 0, 0

    def wrap_finish(self, finish: Callable[..., object]) -> Callable[..., object]:
        """``finish`` (the predictor's post-processing) with the slowfinish faults applied."""

        def finishing(*args: object, **kwargs: object) -> object:
            with self._lock:
                fault = None
                if self._armed:
                    self._finishes += 1
                    fault = self._faults.get(("finish", self._finishes))
            if fault is not None:
                log.warning("injected fault: frame %d finishes %.1f s late", fault.batch, fault.seconds)
                time.sleep(fault.seconds)
            return finish(*args, **kwargs)

        return finishing

    def __call__(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            fault = None
            if self._armed:
                self._batches += 1
                fault = self._faults.get(("batch", self._batches))
        if fault is not None and fault.action == "raise":
            raise InjectedFault(f"injected fault: batch {fault.batch} raises ({ENV_VAR})")
        if fault is not None:
            log.warning("injected fault: batch %d hangs for %.1f s", fault.batch, fault.seconds)
            time.sleep(fault.seconds)
        return self._run_batch(batch)


def from_environment(run_batch: RunBatch) -> FaultInjectingRuntime | None:
    """The wrapper when ``FISHDREAMER_FAULT_INJECTION`` is set, else None (the normal case)."""
    spec = os.environ.get(ENV_VAR, "").strip()
    if not spec:
        return None
    faults = parse_faults(spec)
    log.warning("FAULT INJECTION IS ON (%s=%s): for tests only, never in production", ENV_VAR, spec)
    return FaultInjectingRuntime(run_batch, faults)
