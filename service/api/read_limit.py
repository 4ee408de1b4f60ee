"""A per-member limit on reads: `HJEPA_OWNER_READS_PER_MINUTE` authenticated GETs, as
a token bucket per member, so one member's polling loop cannot take the API from the others.

The bucket holds up to a minute's worth of reads (a burst, such as a page of `hjepa runs` or a
dashboard opening, passes at once) and refills at that rate per minute; a read with the bucket
empty is a 429 whose Retry-After says when the next one will pass. A refused read takes nothing.

The counts live in each API process's memory: reads are cheap, and a database write per read
would cost more than the reads it guards. With several API replicas behind a balancer, each
enforces the limit on the requests it serves. Writes have their own, hourly and database-backed
limits (`service.sweeps.check_admission`).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

from service.sweeps import RateLimited

LOC = ("header", "authorization")  # the rate is the token's member's


class ReadLimiter:
    """`per_minute` reads per key (a member's id): `take(key)` spends one or raises RateLimited."""

    def __init__(self, per_minute: int, clock: Callable[[], float] = time.monotonic):
        self.per_minute = per_minute
        self.capacity = float(per_minute)
        self.rate = per_minute / 60.0  # reads regained per second
        self._clock = clock
        self._buckets: dict[object, tuple[float, float]] = {}  # key -> (reads left, when counted)
        self._lock = threading.Lock()

    def wait_s(self, key: object) -> float:
        """Spend one read of `key` and answer 0, or, with none left, answer the seconds until one is."""
        with self._lock:
            now = self._clock()
            left, then = self._buckets.get(key, (self.capacity, now))
            left = min(self.capacity, left + (now - then) * self.rate)
            if left >= 1:
                self._buckets[key] = (left - 1, now)
                return 0.0
            self._buckets[key] = (left, now)
            return (1 - left) / self.rate

    def take(self, key: object, who: str) -> None:
        wait = self.wait_s(key)
        if wait > 0:
            retry_after = max(1, math.ceil(wait))
            raise RateLimited(LOC, f"{who!r} is over the read limit of {self.per_minute} requests per minute; "
                                   f"retry in {retry_after} s", retry_after)
