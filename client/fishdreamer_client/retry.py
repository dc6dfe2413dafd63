"""When to try a request again: capped exponential back-off that honours the server's retry hint."""

from __future__ import annotations

import random
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Retry:
    """``attempts`` tries in all; the n-th retry waits ``backoff_s * 2**(n-1)`` (capped, jittered ±25 %),
    or the server's ``Retry-After`` / ``retry-after-s`` when that is longer. A call's ``timeout`` bounds
    the whole: no retry is started that could not finish before it."""

    attempts: int = 4
    backoff_s: float = 0.25
    max_backoff_s: float = 10.0
    seed: int | None = 0  # a fixed seed: reproducible schedules; None = system randomness
    _rng: random.Random = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.attempts < 1:
            raise ValueError(f"Retry.attempts must be at least 1, got {self.attempts}")
        object.__setattr__(self, "_rng", random.Random(self.seed))

    def delay(self, retry: int, retry_after_s: float | None = None) -> float:
        """Seconds to wait before retry number ``retry`` (1 = the first retry)."""
        backoff = min(self.max_backoff_s, self.backoff_s * 2 ** max(0, retry - 1)) * (0.75 + 0.5 * self._rng.random())
        return max(backoff, retry_after_s or 0.0)


NO_RETRY = Retry(attempts=1)
