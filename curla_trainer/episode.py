"""Episode rules (paper section 5): when an episode ends, and what it records.

`EpisodeTracker` is a pure stateful core fed one step at a time. The trainer node calls,
for every state k of an episode (step 0 included, whose reward is 0):

    reason = tracker.check(status)          # does state k end the episode? (no state change)
    reward = step_reward(..., terminal=reason)
    outcome = tracker.step(status._replace(reward=reward))

An episode ends when the agent has driven `laps_to_finish` laps, is more than
`max_offset_m` from its lane centre, or has been slower than `low_speed_kmh` for
`low_speed_time_s` without a break. Collisions end it only with `end_on_collision` (not in
the paper), and then only in training: the first collision event of a training episode
ends it as a failure.

Low-speed timer: it runs from the first state below `low_speed_kmh` and resets as soon as a
state is at or above it. At a standstill start the timer starts at t = 0 (no extra grace by
default, `start_grace_s = 0`): the 5 s window itself is the grace, and it gives the same
earliest stop (5 s after the start) as the reference code, whose timer counts from the
episode start. `start_grace_s` shifts the earliest start of the timer later if the sim
needs a settling time.

A collision event is a rising edge of contact: a state whose intensity is above
`collision_threshold` after one at or below it (or the first state of the episode). A
contact that lasts several steps is one event; `contact_steps` counts the states in contact
(each state of that contact), so contact_steps / (steps + 1) is the share of the episode's
states spent in contact.
"""

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from enum import Enum
from typing import NamedTuple

from curla_sim.configtools import parse_enum
from curla_trainer.errors import ConfigError, CurlaTrainerError

# Tolerance on the low-speed duration: sim times are sums of float periods.
_TIME_EPS = 1e-9


class EpisodeError(CurlaTrainerError):
    """The tracker was fed something impossible (time going back, a step after the end)."""


class Termination(Enum):
    """Why an episode ended."""

    LAPS_DONE = 'laps_done'
    """The agent finished the laps (paper: three)."""
    OFF_LANE = 'off_lane'
    """|d| > max_offset_m (paper: more than 3 m off the lane centre)."""
    STOPPED = 'stopped'
    """Slower than 1 km/h for 5 s or more."""
    STEP_CAP = 'step_cap'
    """The configured step cap was reached (not in the paper; a truncation)."""
    ABORTED = 'aborted'
    """Ended from outside (Ctrl-C, shutdown, sim failure); a truncation."""
    BUDGET = 'budget'
    """The run's training step budget ran out in this episode (a truncation)."""
    COLLISION = 'collision'
    """A collision event ended a training episode (`EpisodeRules.end_on_collision`; not in
    the paper); a failure."""

    @property
    def is_failure(self) -> bool:
        """Off-lane, stopped or a collision that ended the episode: the agent failed."""
        return self in (Termination.OFF_LANE, Termination.STOPPED, Termination.COLLISION)

    @property
    def is_terminal_state(self) -> bool:
        """The task ended (3 laps or a failure), as opposed to a cut (cap, abort, budget).

        This is what the terminal reward options see; the learner bootstraps by `bootstraps`.
        """
        return self is Termination.LAPS_DONE or self.is_failure

    @property
    def bootstraps(self) -> bool:
        """The learner bootstraps the last state's value: every ending but a failure.

        3 laps done counts as a cut, like a time limit: the observation holds no lap count,
        so the last state looks like any other on the lap, and treating it as terminal
        would teach a value the agent cannot predict (Pardo et al. 2018, "Time limits in
        reinforcement learning"). Off-lane and stopped are true terminal states.
        """
        return not self.is_failure


@dataclass(frozen=True)
class EpisodeRules:
    """When an episode ends (paper section 5, "An episode ends when ...")."""

    laps_to_finish: float = 3.0
    """Laps after which the episode ends (paper: "finishes three laps")."""
    max_offset_m: float = 3.0
    """Lane-centre distance beyond which it ends, m (paper: "more than 3 metres")."""
    low_speed_kmh: float = 1.0
    """Speed below which the low-speed timer runs, km/h (paper: "less than 1 km/hr")."""
    low_speed_time_s: float = 5.0
    """Time below low_speed_kmh that ends the episode, s (paper: "5 seconds or more")."""
    start_grace_s: float = 0.0
    """Sim time after the start before the low-speed timer may start, s (not in the paper)."""
    max_steps: int = 0
    """Step cap per episode, 0 = none (not in the paper; a truncation when reached)."""
    collision_threshold: float = 0.0
    """Intensity above which the ego counts as in contact, N s (defines a collision event)."""
    end_on_collision: bool = False
    """End a training episode at its first collision event (`Termination.COLLISION`, a
    failure: terminal, and the failure terminal reward where that is on). Not in the paper:
    eq 9's per-step penalty is at most -1 while driving on earns up to +1, so leaning on a
    car costs little. Evaluation episodes drive on through contacts, so their collisions
    per km stay comparable between configurations."""

    def __post_init__(self):
        for name in ('laps_to_finish', 'max_offset_m', 'low_speed_time_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'EpisodeRules.{name} must be finite and > 0, got {value}')
        for name in ('low_speed_kmh', 'start_grace_s', 'collision_threshold'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f'EpisodeRules.{name} must be finite and >= 0, got {value}')
        if int(self.max_steps) != self.max_steps or self.max_steps < 0:
            raise ConfigError(
                f'EpisodeRules.max_steps must be an integer >= 0, got {self.max_steps}'
            )


class StepStatus(NamedTuple):
    """What the episode rules see of one state (from the sim's status and the reward)."""

    sim_time_s: float
    """Sim time of the state, s (monotonic)."""
    speed_kmh: float
    """Ego speed, km/h (forward positive)."""
    d: float
    """Signed lateral offset from the lane centre, m."""
    laps: float
    """Laps driven this episode (1.0 = one lap)."""
    collision_intensity: float = 0.0
    """Collision intensity at this step, N s."""
    reward: float = 0.0
    """Reward of the transition into this state (0 at step 0)."""


def step_status(status: Mapping[str, float], stamp_ns: int, reward: float) -> StepStatus:
    """The episode-rules input for state k: status_k's fields at sim time stamp_k, reward_k.

    The one conversion from status values to `StepStatus`: the trainer node must use it too,
    or the live and recomputed records can differ in the last bit (e.g. of time_s).
    """
    return StepStatus(
        sim_time_s=int(stamp_ns) / 1e9,
        speed_kmh=float(status['speed_kmh']),
        d=float(status['d']),
        laps=float(status['laps']),
        collision_intensity=float(status['collision_intensity']),
        reward=float(reward),
    )


class StepVerdict(NamedTuple):
    """What the tracker concludes from one state."""

    done: bool
    """True if this state ends the episode."""
    reason: Termination | None
    """Why it ended, None while it goes on."""
    step: int
    """Index of this state in the episode (0 = after reset)."""


@dataclass
class EpisodeRecord:
    """One row of metrics.csv: everything measured about one finished episode."""

    episode: int
    """Global episode index (training and evaluation episodes, 0-based)."""
    train_episode: int
    """Training episodes finished before this one (the x axis of the paper's figures)."""
    agent: str
    """Agent name (sca, onefold, curla)."""
    stage: int
    """Curriculum stage: 1 before the switch, 2 from it."""
    evaluation: bool
    """Evaluation episode (deterministic policy, lap start)."""
    laps: float
    """Laps driven (the paper's distance metric, 1.0 = one lap)."""
    distance_m: float
    """Odometer distance, m (integral of |speed| over sim time)."""
    time_s: float
    """Sim time from the first to the last state, s."""
    avg_speed_kmh: float
    """distance / time, km/h (0 for a zero-length episode)."""
    collisions: int
    """Collision events (rising edges of contact)."""
    collisions_per_km: float
    """collisions / distance, with the distance floored at 1 m (finite at a standstill)."""
    episode_return: float
    """Sum of the rewards of the episode's transitions."""
    steps: int
    """Transitions (control steps) in the episode: states fed minus one."""
    termination: Termination
    """Why the episode ended."""
    seed: int
    """Seed the sim was reset with."""
    traffic: int
    """Number of traffic cars in the episode."""
    start_s: float
    """Start position along the lap, m of arc length."""
    wall_time_s: float = 0.0
    """Seconds of the run's training when the episode ended (set by the trainer from the
    run's start; a resumed run counts on from its last kept row; 0 when unknown)."""
    total_steps: int = 0
    """Training environment steps of the run up to the end of this episode (evaluation
    episodes add none: theirs is the count they were evaluated at)."""
    eval_action: str = ''
    """Evaluation action: 'expected' (E[clip(a)]) or 'mean' (clip(mean), the paper's
    greedy); '' for training episodes and for rows from before the column."""
    contact_steps: int = 0
    """States of the episode in contact (intensity > collision_threshold), step 0 included;
    the share of states in contact is contact_steps / (steps + 1)."""
    worker: int = 0
    """The rollout worker that ran it (0 with one worker, and for rows from before the
    column)."""

    def __post_init__(self):
        self.termination = parse_enum(Termination, self.termination)

    def as_row(self) -> dict:
        """Column name -> plain value (the termination as its string).

        A metrics.csv row, an episode summary, an evaluation's JSON row.
        """
        row = {ROW_NAMES.get(k, k): v for k, v in asdict(self).items()}
        row['termination'] = self.termination.value
        return row

    @classmethod
    def from_row(cls, row: Mapping) -> 'EpisodeRecord':
        """Inverse of `as_row`."""
        return cls(**{FIELD_NAMES.get(k, k): v for k, v in row.items()})

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        """Column order of metrics.csv (the column names of `as_row`)."""
        return tuple(ROW_NAMES.get(f.name, f.name) for f in fields(cls))


ROW_NAMES = {'evaluation': 'eval'}
"""Fields whose column (metrics.csv, JSON summaries) has another name: files written
before the field was renamed (it shadowed the builtin) keep reading, and new ones match."""
FIELD_NAMES = {column: name for name, column in ROW_NAMES.items()}


class EpisodeTracker:
    """The episode rules and per-episode bookkeeping for one episode at a time."""

    def __init__(self, rules: EpisodeRules | None = None):
        self.rules = rules or EpisodeRules()
        self.reset()

    def reset(self, step_limit: int | None = None, training: bool = True) -> None:
        """Forget everything: the next `step` is step 0 of a new episode.

        `step_limit` ends the episode after that many transitions with
        `Termination.BUDGET` (the run's remaining step budget); None = no limit.
        `training` says whether `end_on_collision` applies (training episodes only).
        """
        self._limit = step_limit
        self._end_on_collision = bool(self.rules.end_on_collision and training)
        self._count = 0  # states fed
        self._t0_abs = 0.0  # sim time of step 0, s; every other time is counted from it
        self._last_abs = 0.0
        self._last_t = 0.0
        self._last_speed_mps = 0.0
        self._low_since: float | None = None
        self._in_contact = False
        self.distance_m = 0.0
        self.collisions = 0
        self.contact_steps = 0
        self.episode_return = 0.0
        self.laps = 0.0
        self.reason: Termination | None = None

    def set_step_limit(self, step_limit: int | None) -> None:
        """Change the budget limit of `reset` for the states still to come.

        With several workers the steps left in the run's budget shrink while an episode
        runs (the others' steps count too), so the trainer sets it before every state.
        """
        self._limit = step_limit

    @property
    def step_limit(self) -> int | None:
        """The budget limit in force: transitions after which the episode ends (BUDGET)."""
        return self._limit

    @property
    def done(self) -> bool:
        """True once the episode has ended."""
        return self.reason is not None

    @property
    def steps(self) -> int:
        """Transitions so far (states fed minus one)."""
        return max(self._count - 1, 0)

    @property
    def time_s(self) -> float:
        """Sim time from the first state to the last, s."""
        return self._last_t

    @property
    def low_speed_time_s(self) -> float:
        """How long the low-speed timer has been running at the last state, s."""
        if self._low_since is None:
            return 0.0
        return max(self._last_t - self._low_since, 0.0)

    def _elapsed(self, status: StepStatus) -> float:
        """Sim time since step 0, s, to the nanosecond (0 at step 0).

        Counted from the episode's own start, so an episode's record does not depend on
        how long the sim ran before it (a resumed run's fresh world starts at 0): the
        difference of the absolute float times, rounded to whole nanoseconds (the stamps'
        resolution), is the same for the same stamps' differences.
        """
        t = float(status.sim_time_s)
        if not math.isfinite(t):
            raise EpisodeError(f'sim_time_s must be finite, got {t}')
        if self._count == 0:
            return 0.0
        if t < self._last_abs:
            raise EpisodeError(
                f'sim time went back from {self._last_abs} to {t} s; it must be monotonic'
            )
        return round((t - self._t0_abs) * 1e9) / 1e9

    def _evaluate(self, status: StepStatus,
                  t: float) -> tuple[Termination | None, float | None]:
        """Why the state at `t` (`_elapsed`) ends the episode, and the low-speed timer's start."""
        rules = self.rules
        low_since = self._low_since
        if abs(status.speed_kmh) < rules.low_speed_kmh:
            if low_since is None and t >= rules.start_grace_s:
                low_since = t
        else:
            low_since = None

        if status.laps >= rules.laps_to_finish:
            return Termination.LAPS_DONE, low_since
        if abs(status.d) > rules.max_offset_m:
            return Termination.OFF_LANE, low_since
        if (self._end_on_collision and not self._in_contact
                and status.collision_intensity > rules.collision_threshold):
            return Termination.COLLISION, low_since
        if low_since is not None and t - low_since >= rules.low_speed_time_s - _TIME_EPS:
            return Termination.STOPPED, low_since
        if rules.max_steps and self._count >= rules.max_steps:
            return Termination.STEP_CAP, low_since
        if self._limit is not None and self._count >= self._limit:
            return Termination.BUDGET, low_since
        return None, low_since

    def check(self, status: StepStatus) -> Termination | None:
        """Why this state would end the episode (None: it goes on); changes nothing."""
        if self.done:
            raise EpisodeError(f'episode already ended ({self.reason.value}); call reset()')
        return self._evaluate(status, self._elapsed(status))[0]

    def step(self, status: StepStatus) -> StepVerdict:
        """Feed one state (step 0 first) and its reward; returns whether it ends the episode."""
        if self.done:
            raise EpisodeError(f'episode already ended ({self.reason.value}); call reset()')
        t = self._elapsed(status)
        reason, low_since = self._evaluate(status, t)
        speed_mps = abs(float(status.speed_kmh)) / 3.6
        if self._count == 0:
            self._t0_abs = float(status.sim_time_s)
        else:
            dt = t - self._last_t
            self.distance_m += 0.5 * (self._last_speed_mps + speed_mps) * dt
            self.episode_return += float(status.reward)
        contact = status.collision_intensity > self.rules.collision_threshold
        if contact and not self._in_contact:
            self.collisions += 1
        self.contact_steps += int(contact)
        self._in_contact = contact
        self._low_since = low_since
        self._last_t = t
        self._last_abs = float(status.sim_time_s)
        self._last_speed_mps = speed_mps
        self.laps = float(status.laps)
        index = self._count
        self._count += 1
        self.reason = reason
        return StepVerdict(reason is not None, reason, index)

    def abort(self, reason: Termination = Termination.ABORTED) -> None:
        """End the episode from outside (keeps the counters for the record)."""
        if not self.done:
            self.reason = parse_enum(Termination, reason)

    def record(
        self,
        *,
        episode: int,
        train_episode: int,
        agent: str,
        stage: int,
        evaluation: bool,  # the record's field name
        seed: int,
        traffic: int,
        start_s: float,
        wall_time_s: float = 0.0,
        total_steps: int = 0,
        eval_action: str = '',
        worker: int = 0,
    ) -> EpisodeRecord:
        """The finished episode's record (raises if it has not ended)."""
        if not self.done:
            raise EpisodeError('record() before the episode ended; call abort() to end it')
        time_s = self.time_s
        avg = self.distance_m / time_s * 3.6 if time_s > 0.0 else 0.0
        per_km = self.collisions / (max(self.distance_m, 1.0) / 1000.0)
        return EpisodeRecord(
            episode=int(episode),
            train_episode=int(train_episode),
            agent=str(agent),
            stage=int(stage),
            evaluation=bool(evaluation),
            laps=self.laps,
            distance_m=self.distance_m,
            time_s=time_s,
            avg_speed_kmh=avg,
            collisions=self.collisions,
            collisions_per_km=per_km,
            episode_return=self.episode_return,
            steps=self.steps,
            termination=self.reason,
            seed=int(seed),
            traffic=int(traffic),
            start_s=float(start_s),
            wall_time_s=float(wall_time_s),
            total_steps=int(total_steps),
            eval_action=str(eval_action),
            contact_steps=self.contact_steps,
            worker=int(worker),
        )
