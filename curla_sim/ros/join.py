"""Join the parts of one lockstep step on their header stamp (pure: no rclpy).

The agent node joins latent + status + reward with it, the sim bench's controller image +
status; it lives here, under the lowest layer, so both can use the one implementation.
"""

from dataclasses import dataclass, field
from typing import Any


@dataclass
class _Entry:
    first_seen: float
    finished_before: int
    """How many stamps had completed when this one first appeared."""
    parts: dict[str, Any] = field(default_factory=dict)


class StampJoin:
    """Collect named parts per stamp; hand back a step once every required part arrived.

    `put` returns the complete `{part: value}` dict of a stamp the moment its last part
    arrives, and forgets every older stamp (they can no longer complete in a lockstep
    loop). A part for a stamp already handled is discarded (`last_drop` says 'duplicate'
    for the stamp just handled, else 'stale stamp'); a second copy of a part of a pending
    stamp replaces the first ('duplicate'). Beyond `capacity` pending stamps the newest is
    discarded: in lockstep the real step is the oldest pending one, and stamps ahead of
    it can only come from someone else. `expire(now)` hands back stamps that waited
    longer than `timeout_s` and have at least `partial_ok` parts, so a caller can act on a
    step whose reward never came, but only if no stamp completed since they first
    appeared (the loop is then waiting on them; one that did not stop it is not the
    loop's step).
    """

    def __init__(self, required: tuple[str, ...], capacity: int = 16,
                 timeout_s: float = 1.0, partial_ok: tuple[str, ...] = ()):
        self.required = tuple(required)
        self.capacity = capacity
        self.timeout_s = timeout_s
        self.partial_ok = tuple(partial_ok)
        self._entries: dict[int, _Entry] = {}
        self._done_up_to: int | None = None
        self._n_finished = 0
        self.n_discarded = 0
        self.last_drop: str | None = None
        """Why the last `put` discarded its part (None: it did not)."""

    def __len__(self) -> int:
        return len(self._entries)

    def put(self, stamp_ns: int, part: str, value: Any, now: float) -> dict[str, Any] | None:
        """Add one part; return the full step when this completes its stamp."""
        if part not in self.required:
            raise KeyError(f'unknown part {part!r}; expected one of {self.required}')
        self.last_drop = None
        if self._done_up_to is not None and stamp_ns <= self._done_up_to:
            # a late or duplicate part of a step already handled
            self.last_drop = 'duplicate' if stamp_ns == self._done_up_to else 'stale stamp'
            self.n_discarded += 1
            return None
        entry = self._entries.get(stamp_ns)
        if entry is None:
            entry = self._entries[stamp_ns] = _Entry(now, self._n_finished)
        elif part in entry.parts:
            self.last_drop = 'duplicate'  # the earlier copy is replaced
        entry.parts[part] = value
        if all(p in entry.parts for p in self.required):
            return self._finish(stamp_ns)
        while len(self._entries) > self.capacity:
            newest = max(self._entries)
            del self._entries[newest]
            self.n_discarded += 1
            if newest == stamp_ns:
                self.last_drop = 'over capacity'
        return None

    def expire(self, now: float, accept=None) -> list[tuple[int, dict[str, Any]]]:
        """Pop stamps older than timeout_s, handing back the usable ones, oldest first.

        Usable: every partial_ok part is there, no stamp completed since it appeared, and
        `accept(parts)` (when given) holds. The others are discarded and, unlike a usable
        one, do not count as handled (a later part of an older stamp still joins).
        """
        out = []
        for stamp in sorted(self._entries):
            entry = self._entries.get(stamp)
            if entry is None or now - entry.first_seen < self.timeout_s:
                continue
            usable = (entry.finished_before == self._n_finished and bool(self.partial_ok)
                      and all(p in entry.parts for p in self.partial_ok)
                      and (accept is None or accept(entry.parts)))
            if usable:
                out.append((stamp, self._finish(stamp)))
            else:
                del self._entries[stamp]
                self.n_discarded += 1
        return out

    def _finish(self, stamp_ns: int) -> dict[str, Any]:
        parts = self._entries.pop(stamp_ns).parts
        for older in [s for s in self._entries if s < stamp_ns]:
            del self._entries[older]
            self.n_discarded += 1
        self._done_up_to = stamp_ns
        self._n_finished += 1
        return parts

    def reset(self) -> None:
        """Forget every stamp (for a sim whose clock restarted)."""
        self._entries.clear()
        self._done_up_to = None
