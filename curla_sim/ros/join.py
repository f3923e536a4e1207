"""Join the parts of one lockstep step on their header stamp (pure: no rclpy).

The agent node joins latent + status + reward with it, the sim bench's controller image +
status; it lives here, under the lowest layer, so both can use the one implementation.
"""

from dataclasses import dataclass, field
from typing import Any


@dataclass
class _Entry:
    first_seen: float
    parts: dict[str, Any] = field(default_factory=dict)


class StampJoin:
    """Collect named parts per stamp; hand back a step once every required part arrived.

    `put` returns the complete `{part: value}` dict of a stamp the moment its last part
    arrives, and forgets every older stamp (they can no longer complete in a lockstep
    loop). `expire(now)` hands back stamps that waited longer than `timeout_s` and have
    at least `partial_ok` parts, so a caller can act on a step whose reward never came.
    """

    def __init__(self, required: tuple[str, ...], capacity: int = 16,
                 timeout_s: float = 1.0, partial_ok: tuple[str, ...] = ()):
        self.required = tuple(required)
        self.capacity = capacity
        self.timeout_s = timeout_s
        self.partial_ok = tuple(partial_ok)
        self._entries: dict[int, _Entry] = {}
        self._done_up_to: int | None = None
        self.n_discarded = 0

    def __len__(self) -> int:
        return len(self._entries)

    def put(self, stamp_ns: int, part: str, value: Any, now: float) -> dict[str, Any] | None:
        """Add one part; return the full step when this completes its stamp."""
        if part not in self.required:
            raise KeyError(f'unknown part {part!r}; expected one of {self.required}')
        if self._done_up_to is not None and stamp_ns <= self._done_up_to:
            self.n_discarded += 1  # a late or duplicate part of a step already handled
            return None
        entry = self._entries.setdefault(stamp_ns, _Entry(first_seen=now))
        entry.parts[part] = value
        if all(p in entry.parts for p in self.required):
            return self._finish(stamp_ns)
        while len(self._entries) > self.capacity:
            del self._entries[min(self._entries)]
            self.n_discarded += 1
        return None

    def expire(self, now: float) -> list[tuple[int, dict[str, Any]]]:
        """Pop stamps older than timeout_s: usable ones (with every partial_ok part) first."""
        out = []
        for stamp in sorted(self._entries):
            entry = self._entries.get(stamp)
            if entry is None or now - entry.first_seen < self.timeout_s:
                continue
            if self.partial_ok and all(p in entry.parts for p in self.partial_ok):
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
        return parts

    def reset(self) -> None:
        """Forget every stamp (for a sim whose clock restarted)."""
        self._entries.clear()
        self._done_up_to = None
