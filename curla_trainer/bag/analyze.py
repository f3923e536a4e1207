"""`curla bag analyze`: recompute the per-episode records of a run from its bag alone.

The bag is the source of truth. The same pure core the trainer runs live,
`curla_trainer.episode.EpisodeTracker`, is fed the same states, built by the same
function `step_status` from the recorded `/vehicle/status` (STATUS_FIELDS) and
`/trainer/reward` (REWARD_FIELDS) joined on header.stamp, so for the same episodes the
records equal the trainer's `metrics.csv` row for row. Fields the bag does not measure
(agent, stage, seed, traffic, start_s, train_episode, wall time, evaluation action) come
from the trainer's `/trainer/episode` JSON summary when it is there.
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


def read_steps(reader: BagReader) -> tuple[list[Step], dict[int, dict]]:
    """Join status and reward on header.stamp (receive order); also the episode summaries."""
    statuses: dict[tuple[int, int], dict] = {}
    rewards: dict[tuple[int, int], dict] = {}
    order: list[tuple[int, int]] = []
    summaries: dict[int, dict] = {}
    run, last_status = 0, -1
    wanted = (topics.STATUS, topics.REWARD, topics.EPISODE)
    for msg, decoded in reader.scan(decode=(topics.EPISODE,), topics=wanted):
        if msg.topic == topics.EPISODE:
            parsed = episode_summary(getattr(decoded, 'data', None))
            if parsed is not None:
                summaries[(run, parsed[0])] = parsed[1]
            continue
        try:
            stamp, values = joint_state_values(msg.data)
        except (struct.error, UnicodeDecodeError, IndexError) as exc:
            raise BagError(f'{reader.path}: a {msg.topic} message is not a JointState '
                           f'record ({exc})') from None
        if msg.topic == topics.STATUS:
            # Sim time only goes back when a new sim process started (a graph restarted
            # after a node died): its stamps start again, so they join within their run.
            if stamp < last_status:
                run += 1
            last_status = stamp
        key = (run, stamp)
        table = statuses if msg.topic == topics.STATUS else rewards
        if key not in statuses and key not in rewards:
            order.append(key)
        table[key] = values
    steps = [Step(k[1], statuses[k], rewards[k], k[0]) for k in order
             if k in statuses and k in rewards]
    return steps, summaries


def _context(summary: Mapping, episode: int, evaluation: bool) -> dict:
    """The record fields the bag does not measure, from the trainer's summary."""
    defaults = {'train_episode': 0, 'agent': '', 'stage': 0, 'seed': 0, 'traffic': 0,
                'start_s': 0.0, 'wall_time_s': 0.0, 'total_steps': 0, 'eval_action': '',
                'worker': 0}
    out = {k: summary.get(k, v) for k, v in defaults.items()}
    out['episode'] = int(summary.get('episode', episode))
    out['evaluation'] = bool(summary.get('eval', evaluation))
    return out


def split_episodes(steps: Iterable[Step]) -> list[tuple[int, list[Step]]]:
    """Group consecutive states by the trainer's episode index (reward 'episode' field)."""
    groups: list[tuple[int, list[Step]]] = []
    for step in steps:
        index = int(step.reward.get('episode', step.status.get('episode', 0)))
        if not groups or groups[-1][0] != index or groups[-1][1][-1].run != step.run:
            groups.append((index, []))
        groups[-1][1].append(step)
    return groups


def analyze_steps(steps: Iterable[Step], summaries: Mapping[int, dict] | None = None,
                  rules: EpisodeRules | None = None) -> list[EpisodeAnalysis]:
    """Feed each episode's states to a fresh tracker, as the trainer did; one record each."""
    # keyed by (run, sim episode); plain sim-episode keys count as run 0
    summaries = {k if isinstance(k, tuple) else (0, k): v for k, v in (summaries or {}).items()}
    tracker = EpisodeTracker(rules)
    out = []
    groups = split_episodes(steps)
    for position, (index, group) in enumerate(groups):
        key = (group[0].run, index)
        if summaries and key not in summaries and position < len(groups) - 1:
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
        record = tracker.record(**_context(summary, index, evaluation))
        out.append(EpisodeAnalysis(record, used, complete, done_matches, summary))
    # After a restart from a checkpoint the graph redoes the episodes since it (a later
    # file of the same bag): the last run of an episode is the one metrics.csv kept.
    last = {a.record.episode: i for i, a in enumerate(out)}
    return [a for i, a in enumerate(out) if last[a.record.episode] == i]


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
                       'collisions_per_km', 'episode_return', 'steps', 'termination')
    diffs = {}
    for name in names:
        a, b = getattr(ours, name), getattr(theirs, name)
        if a != b:
            diffs[name] = (a, b)
    return diffs
