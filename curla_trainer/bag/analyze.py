"""`curla bag analyze`: recompute the per-episode records of a run from its bag alone.

The bag is the source of truth. The same pure core the trainer runs live,
`curla_trainer.episode.EpisodeTracker`, is fed the same states, built by the same
function `step_status` from the recorded `/vehicle/status` (STATUS_FIELDS) and
`/trainer/reward` (REWARD_FIELDS) joined on header.stamp, so for the same episodes the
records equal the trainer's `metrics.csv` row for row. Fields the bag does not measure
(agent, stage, seed, traffic, start_s, train_episode, wall time, evaluation action) come
from the trainer's `/trainer/episode` JSON summary when it is there.

A bag of `curla train --workers N` (N > 1) holds each worker's status and reward under
/w<k>. Each worker's streams are read apart (the workers' sims keep their own sim time
and may stamp the same instants, so status and reward join within a worker), each
summary goes with its `worker`'s episode, and the records, merged, come in the trainer's
episode order: they equal metrics.csv, whose `worker` column says whose each row is.
"""

import struct
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from curla_sim.ros import topics
from curla_trainer.bag.cdr import episode_summary, joint_state_values
from curla_trainer.bag.reader import BagError, BagReader
from curla_trainer.episode import EpisodeRecord, EpisodeRules, EpisodeTracker, step_status


@dataclass
class Step:
    """One joined state of the bag: status_k and reward_k with the same stamp."""

    stamp_ns: int
    status: dict[str, float]
    reward: dict[str, float]
    run: int = 0
    """Which start of the graph recorded it (0, then 1 after a restart, ...)."""
    worker: int = 0
    """The rollout worker whose state it is (0 with one worker)."""


@dataclass
class EpisodeAnalysis:
    """One episode recomputed from the bag."""

    record: EpisodeRecord
    """The record, as the live trainer computes it."""
    steps: list[Step]
    """The joined states of the episode, step 0 first."""
    complete: bool
    """False when the bag ends before the episode does (killed run: termination aborted),
    or misses some of its states (its recorder was restarted during it)."""
    done_matches: bool
    """The recomputed end is the step the trainer marked done = 1."""
    summary: dict = field(default_factory=dict)
    """The trainer's `/trainer/episode` JSON for this episode ({} when absent)."""


def _joined_topic(topic: str) -> bool:
    """A topic `read_steps` reads: a worker's status or reward, or the episode summaries."""
    worker, name = topics.worker_topic(topic)
    return (worker is not None and name in (topics.STATUS, topics.REWARD)
            or topic == topics.EPISODE)


class WorkerRuns:
    """Which start of the graph each worker's states come from (0, then 1, ...).

    Sim time only goes back when a new sim process started (a graph restarted after a node
    died): its stamps start again, so states and summaries pair within their run.
    """

    def __init__(self):
        self._run: dict[int, int] = {}
        self._last_status: dict[int, int] = {}

    def status(self, worker: int, stamp_ns: int) -> int:
        """A status of `worker` stamped `stamp_ns` arrived: the run it belongs to."""
        if stamp_ns < self._last_status.get(worker, -1):
            self._run[worker] = self._run.get(worker, 0) + 1
        self._last_status[worker] = stamp_ns
        return self.of(worker)

    def of(self, worker: int) -> int:
        """The run `worker`'s states are in now."""
        return self._run.get(worker, 0)


def read_steps(reader: BagReader) -> tuple[list[Step], dict[tuple[int, int, int], dict]]:
    """Join each worker's status and reward on header.stamp (receive order); the summaries.

    The summaries are keyed by (worker, run, sim episode): the summary's `worker` (0 when
    it has none), the run of that worker's states it came in, the sim's episode id.
    """
    statuses: dict[tuple[int, int, int], dict] = {}
    rewards: dict[tuple[int, int, int], dict] = {}
    order: list[tuple[int, int, int]] = []
    summaries: dict[tuple[int, int, int], dict] = {}
    runs = WorkerRuns()
    for msg, decoded in reader.scan(decode=(topics.EPISODE,), topics=_joined_topic):
        if msg.topic == topics.EPISODE:
            parsed = episode_summary(getattr(decoded, 'data', None))
            if parsed is not None:
                worker = summary_worker(parsed[1])
                summaries[(worker, runs.of(worker), parsed[0])] = parsed[1]
            continue
        try:
            stamp, values = joint_state_values(msg.data)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise BagError(f'{reader.path}: a {msg.topic} message is not a JointState '
                           f'record ({exc})') from None
        worker, name = topics.worker_topic(msg.topic)
        if name == topics.STATUS:
            runs.status(worker, stamp)
        key = (worker, runs.of(worker), stamp)
        table = statuses if name == topics.STATUS else rewards
        if key not in statuses and key not in rewards:
            order.append(key)
        table[key] = values
    steps = [Step(k[2], statuses[k], rewards[k], k[1], k[0]) for k in order
             if k in statuses and k in rewards]
    return steps, summaries


def summary_worker(summary: Mapping) -> int:
    """The worker of an episode summary (0 without one, as before workers)."""
    try:
        return int(summary.get('worker', 0) or 0)
    except (TypeError, ValueError):
        return 0


def _summary_key(key) -> tuple[int, int, int]:
    """(worker, run, sim episode) of a summaries key: a sim episode, (run, it) or this."""
    if not isinstance(key, tuple):
        return 0, 0, key
    return (0, *key) if len(key) == 2 else key


def _context(summary: Mapping, episode: int, evaluation: bool, worker: int = 0) -> dict:
    """The record fields the bag does not measure, from the trainer's summary."""
    defaults = {'train_episode': 0, 'agent': '', 'stage': 0, 'seed': 0, 'traffic': 0,
                'start_s': 0.0, 'wall_time_s': 0.0, 'total_steps': 0, 'eval_action': '',
                'worker': worker}
    out = {k: summary.get(k, v) for k, v in defaults.items()}
    out['episode'] = int(summary.get('episode', episode))
    out['evaluation'] = bool(summary.get('eval', evaluation))
    return out


def split_episodes(steps: Iterable[Step]) -> list[tuple[int, list[Step]]]:
    """Group each worker's consecutive states by the episode index (reward 'episode' field).

    The groups come in the order of their first state; a worker's states go to its own
    groups, whatever other workers' come between them.
    """
    groups: list[tuple[int, list[Step]]] = []
    current: dict[int, int] = {}
    """worker -> the position of its group under way"""
    for step in steps:
        index = int(step.reward.get('episode', step.status.get('episode', 0)))
        at = current.get(step.worker)
        if at is None or groups[at][0] != index or groups[at][1][-1].run != step.run:
            current[step.worker] = at = len(groups)
            groups.append((index, []))
        groups[at][1].append(step)
    return groups


def analyze_steps(steps: Iterable[Step], summaries: Mapping | None = None,
                  rules: EpisodeRules | None = None) -> list[EpisodeAnalysis]:
    """Feed each episode's states to a fresh tracker, as the trainer did; one record each.

    `summaries` are keyed by (worker, run, sim episode) as `read_steps` gives them; a plain
    sim episode or (run, sim episode) is worker 0's (run 0's). With several workers the
    records come in the trainer's episode order (those without a summary last).
    """
    summaries = {_summary_key(k): v for k, v in (summaries or {}).items()}
    tracker = EpisodeTracker(rules)
    out = []
    groups = split_episodes(steps)
    last_of = {group[0].worker: position for position, (_, group) in enumerate(groups)}
    for position, (index, group) in enumerate(groups):
        worker = group[0].worker
        key = (worker, group[0].run, index)
        if summaries and key not in summaries and position != last_of[worker]:
            # The trainer moved on without a record: it restarted this episode (its step 0
            # went unanswered), so no metrics row exists for it either.
            continue
        summary = dict(summaries.get(key, {}))
        # The trainer's summary carries the episode rules it ran with (e.g. a step cap).
        tracker.rules = rules or EpisodeRules(**summary.get('rules', {}))
        # ... and the step budget left when it started (a training run with --total-steps).
        evaluation = bool(group[0].status.get('eval', 0.0))
        tracker.reset(step_limit=summary.get('step_limit'), training=not evaluation)
        used: list[Step] = []
        end_step = None
        for step in group:
            outcome = tracker.step(step_status(step.status, step.stamp_ns,
                                               step.reward.get('reward', 0.0)))
            used.append(step)
            if outcome.done:
                end_step = step
                break
        # A recorder restarted during the episode left a gap in its states (or a head
        # only): the record would be of part of it.
        whole = all(int(step.reward.get('step', i)) == i for i, step in enumerate(used))
        complete = tracker.done and whole
        if not complete:
            tracker.abort()
        marked = next((s for s in group if s.reward.get('done', 0.0) >= 0.5), None)
        done_matches = marked is end_step
        record = tracker.record(**_context(summary, index, evaluation, worker))
        out.append(EpisodeAnalysis(record, used, complete, done_matches, summary))
    # After a restart from a checkpoint the graph redoes the episodes since it (a later
    # file of the same bag): the last run of an episode is the one metrics.csv kept. An
    # episode is the trainer's number when its summary is there, else its worker's sim id.
    def episode_key(a: EpisodeAnalysis):
        return a.record.episode if a.summary else (a.record.worker, a.record.episode)

    last = {episode_key(a): i for i, a in enumerate(out)}
    out = [a for i, a in enumerate(out) if last[episode_key(a)] == i]
    if len(last_of) > 1:
        # Several workers: merged in the trainer's episode order (WorkerLoop's), as
        # metrics.csv; their states began in whatever order the workers reset.
        out.sort(key=lambda a: (0, a.record.episode) if a.summary else (1, 0))
    return out


def analyze_bag(path, rules: EpisodeRules | None = None) -> tuple[list[EpisodeAnalysis],
                                                                   list[str]]:
    """Recompute every episode in the bag; returns the analyses and the reader's warnings."""
    reader = BagReader(path)
    steps, summaries = read_steps(reader)
    return analyze_steps(steps, summaries, rules), list(reader.warnings)


def compare_records(ours: EpisodeRecord, theirs: EpisodeRecord,
                    fields: Iterable[str] | None = None) -> dict[str, tuple]:
    """Fields whose values differ: name -> (recomputed, live). Empty when they agree."""
    names = fields or ('evaluation', 'laps', 'distance_m', 'time_s', 'avg_speed_kmh', 'collisions',
                       'collisions_per_km', 'episode_return', 'steps', 'termination', 'worker')
    diffs = {}
    for name in names:
        a, b = getattr(ours, name), getattr(theirs, name)
        if a != b:
            diffs[name] = (a, b)
    return diffs
