"""Input validation of the graph's nodes: what a node drops, why, and how many (pure: no rclpy).

Every subscription callback of the four nodes turns its message into values through one of
these checks; a message that fails is dropped with a throttled warning and counted per
reason in a `DropCounter`, whose `summary()` each node logs when it is destroyed. The
checks take the message's fields (duck-typed: anything with `name`, `position`, `header`),
so they are unit-tested without ROS (tests/test_drops.py).

What a check can and cannot tell apart is written up in README.md ("Robustness"): a
well-formed message with exactly the stamp (and step, episode) the receiver expects next is
indistinguishable from the real one without authenticating the sender.
"""

import math
from collections import OrderedDict
from collections.abc import Iterable, Mapping, Sequence

from curla_sim.ros import topics

RANGE_TOLERANCE = 1e-6
"""Controls this close outside their box are float rounding, not out of range (clamped)."""

CONTROL_BOX = {'steer': (-1.0, 1.0), 'throttle': (0.0, 1.0), 'brake': (0.0, 1.0)}
STATUS_BOX = {'eval': (0.0, 1.0), **CONTROL_BOX}
STATUS_COUNTS = ('step', 'episode')
STATUS_FLAGS = ('eval',)
REWARD_COUNTS = ('step', 'episode')
REWARD_FLAGS = ('done', 'truncated')


class Rejected(ValueError):
    """A message a node drops: `reason` is its counter key, the text says what was wrong."""

    def __init__(self, reason: str, detail: str):
        super().__init__(detail)
        self.reason = reason


class DropCounter:
    """How many messages a node dropped, per reason ('status missing fields', ...)."""

    def __init__(self):
        self.counts: dict[str, int] = {}

    def drop(self, reason: str) -> int:
        """Count one dropped message; returns how many of this reason so far."""
        self.counts[reason] = self.counts.get(reason, 0) + 1
        return self.counts[reason]

    @property
    def total(self) -> int:
        """Messages dropped for any reason."""
        return sum(self.counts.values())

    def summary(self) -> str:
        """'dropped: status missing fields 12, control stale stamp 3' or 'dropped nothing'.

        Most frequent reason first (ties by name), so the line is the same for the same counts.
        """
        if not self.counts:
            return 'dropped nothing'
        ranked = sorted(self.counts.items(), key=lambda kv: (-kv[1], kv[0]))
        return 'dropped: ' + ', '.join(f'{reason} {n}' for reason, n in ranked)


def warn_drop(logger, drops: DropCounter, reason: str, detail: str,
              throttle_s: float = 2.0) -> int:
    """Count a dropped message and warn: the first of each reason always, then throttled.

    `logger` is an rclpy logger (anything with `warning(msg, **kwargs)`); rclpy throttles
    per call site, so without the first-of-a-reason line one busy reason would hide the rest.
    """
    n = drops.drop(reason)
    text = f'dropped {reason} (#{n}): {detail}'
    if n == 1:
        logger.warning(text)
    else:
        logger.warning(text, throttle_duration_sec=throttle_s)
    return n


# --- named-value records (JointState) ---------------------------------------------------

def named_record(msg, required: Sequence[str], optional: Sequence[str] = ()) -> dict[str, float]:
    """The `required` (and present `optional`) values of a JointState; Rejected if unusable.

    Reasons: 'malformed' (name and position lengths differ, a name twice), 'missing fields',
    'not finite' (NaN or inf in a value this record uses).
    """
    names, positions = list(msg.name), list(msg.position)
    if len(names) != len(positions):
        raise Rejected('malformed', f'{len(names)} names but {len(positions)} positions')
    values = dict(zip(names, positions, strict=True))
    if len(values) != len(names):
        twice = sorted({n for n in names if names.count(n) > 1})
        raise Rejected('malformed', f'names {twice} appear more than once')
    missing = [n for n in required if n not in values]
    if missing:
        raise Rejected('missing fields', f'lacks {missing}; has {sorted(values)}')
    out = {n: float(values[n]) for n in (*required, *(o for o in optional if o in values))}
    bad = sorted(n for n, v in out.items() if not math.isfinite(v))
    if bad:
        raise Rejected('not finite', f'{bad} not finite: {[out[n] for n in bad]}')
    return out


def check_box(values: Mapping[str, float], box: Mapping[str, tuple[float, float]],
              tolerance: float = 0.0) -> None:
    """Rejected('out of range') unless every boxed value lies in [low - tol, high + tol]."""
    outside = {n: v for n, v in values.items()
               if n in box and not box[n][0] - tolerance <= v <= box[n][1] + tolerance}
    if outside:
        raise Rejected('out of range', f'{outside} outside {[box[n] for n in outside]}')


def check_counts(values: Mapping[str, float], counts: Iterable[str] = (),
                 flags: Iterable[str] = ()) -> None:
    """Rejected('out of range') unless `counts` are integers >= 0 and `flags` are 0 or 1."""
    bad = {n: values[n] for n in counts if values[n] < 0 or values[n] != int(values[n])}
    bad.update({n: values[n] for n in flags if values[n] not in (0.0, 1.0)})
    if bad:
        raise Rejected('out of range', f'{bad}: counts must be integers >= 0, flags 0 or 1')


def control_values(msg, clamp: bool = False) -> dict[str, float]:
    """steer, throttle (and brake when sent) of a control; out of the box: Rejected or clamped.

    A value within RANGE_TOLERANCE of its box is rounding and always clamped; further out
    it is Rejected('out of range'), unless `clamp` (free run, where no transition depends
    on it). NaN/inf are always Rejected: they mean nothing.
    """
    values = named_record(msg, topics.CONTROL_FIELDS, ('brake',))
    if not clamp:
        check_box(values, CONTROL_BOX, RANGE_TOLERANCE)
    return {n: min(max(v, CONTROL_BOX[n][0]), CONTROL_BOX[n][1]) for n, v in values.items()}


def status_values(msg) -> dict[str, float]:
    """Every topics.STATUS_FIELDS value of a vehicle status; Rejected if one is unusable.

    The fields that came later (`topics.STATUS_LATER_FIELDS`: older bags, tools) take their
    no-car values when absent.
    """
    later = topics.STATUS_LATER_FIELDS
    required = tuple(n for n in topics.STATUS_FIELDS if n not in later)
    values = {**later, **named_record(msg, required, tuple(later))}
    values = {n: values[n] for n in topics.STATUS_FIELDS}
    check_counts(values, STATUS_COUNTS, STATUS_FLAGS)
    check_box(values, STATUS_BOX, RANGE_TOLERANCE)
    return values


def reward_values(msg) -> dict[str, float]:
    """Every topics.REWARD_FIELDS value of a reward; Rejected if one is unusable.

    done and truncated are 0 or 1 and truncated implies done (a cut episode is over).
    `truncated` came later than the others: without it, it is 0 (older bags, tools).
    """
    required = tuple(n for n in topics.REWARD_FIELDS if n != 'truncated')
    values = {'truncated': 0.0, **named_record(msg, required, ('truncated',))}
    values = {n: values[n] for n in topics.REWARD_FIELDS}
    check_counts(values, REWARD_COUNTS, REWARD_FLAGS)
    if values['truncated'] > values['done']:
        raise Rejected('out of range', 'truncated without done')
    return values


# --- stamps and sequences ----------------------------------------------------------------

def control_stamp_problem(stamp_ns: int, expected_ns: int | None,
                          answered_ns: int | None) -> str | None:
    """Why a lockstep control does not answer the sim's last step (None: it does).

    `expected_ns` is the stamp the sim last published (None before the first reset),
    `answered_ns` the stamp of the last control it stepped on.
    """
    if expected_ns is None:
        return 'before reset'
    if stamp_ns == expected_ns:
        return None
    if stamp_ns == answered_ns:
        return 'duplicate'
    return 'stale stamp' if stamp_ns < expected_ns else 'future stamp'


class RecentStamps:
    """The last `capacity` stamps a node handled: a message with one of them is a duplicate."""

    def __init__(self, capacity: int = 64):
        self.capacity = capacity
        self._stamps: OrderedDict[int, None] = OrderedDict()

    def __contains__(self, stamp_ns: int) -> bool:
        return stamp_ns in self._stamps

    def add(self, stamp_ns: int) -> None:
        """Remember `stamp_ns`; the oldest remembered one is forgotten beyond capacity."""
        self._stamps[stamp_ns] = None
        while len(self._stamps) > self.capacity:
            self._stamps.popitem(last=False)


class StatusSequence:
    """The one status the trainer accepts next: sim episode E, step k, stamped t0 + k * period.

    The sim's reset reply (a service answer, not a topic) gives E and t0 (the stamp of step
    0) and the control period, so every accepted status has exactly the stamp the sim gives
    that step: a stale, replayed, future, off-grid or other-episode status is refused with
    the reason. Without a period (an older sim) a stamp must be later than the last one.
    Step-0 statuses that arrive before the reply are held (first copy per episode and
    stamp, at most `hold_capacity`) and the one matching the reply is handed back by
    `begin`.
    """

    def __init__(self, hold_capacity: int = 16):
        self.hold_capacity = hold_capacity
        self.episode: int | None = None
        self.next_step = 0
        self._t0 = 0
        self._period: int | None = None
        self._last_stamp: int | None = None
        self._held: dict[tuple[int, int], object] = {}

    def await_reset(self) -> None:
        """A reset was asked for: no episode is current until its reply."""
        self.episode = None
        self._held.clear()

    def hold(self, episode: int, step: int, stamp_ns: int, item) -> str | None:
        """Keep an early step 0 until the reply says which is the sim's; else the reason."""
        if step != 0:
            return 'between episodes'
        key = (episode, stamp_ns)
        if key in self._held:
            return 'duplicate'
        if len(self._held) >= self.hold_capacity:
            return 'early overflow'
        self._held[key] = item
        return None

    def begin(self, episode: int, stamp0_ns: int, period_ns: int | None) -> tuple[object, int]:
        """Start the reply's episode; returns (the held step 0 that matches or None, others)."""
        self.episode, self._t0 = int(episode), int(stamp0_ns)
        self._period = int(period_ns) if period_ns else None
        self.next_step, self._last_stamp = 0, None
        item = self._held.pop((self.episode, self._t0), None)
        others = len(self._held)
        self._held.clear()
        return item, others

    def end(self) -> None:
        """The episode is over: nothing is accepted until the next `begin`."""
        self.episode = None

    def expected_stamp(self, step: int) -> int | None:
        """The sim's stamp of `step` in this episode (None without a period, step > 0)."""
        if step == 0:
            return self._t0
        return None if self._period is None else self._t0 + step * self._period

    def admit(self, episode: int, step: int, stamp_ns: int) -> str | None:
        """Accept the status if it is the next one (and advance), else return why not."""
        if self.episode is None:
            return 'between episodes'
        if episode != self.episode:
            return 'wrong episode'
        if step < self.next_step:
            replay = step == self.next_step - 1 and stamp_ns == self._last_stamp
            return 'duplicate' if replay else 'stale step'
        if step > self.next_step:
            return 'unexpected step'
        expected = self.expected_stamp(step)
        if expected is not None and stamp_ns != expected:
            return 'wrong stamp'
        if expected is None and self._last_stamp is not None and stamp_ns <= self._last_stamp:
            return 'wrong stamp'
        self.next_step, self._last_stamp = step + 1, stamp_ns
        return None
