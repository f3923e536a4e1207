"""`curla bag info`: what a bag holds (topics, counts, time span, episodes, size)."""

import json
from dataclasses import asdict, dataclass, field

from curla_sim.ros import topics
from curla_trainer.bag.analyze import WorkerRuns, summary_worker
from curla_trainer.bag.cdr import episode_summary, joint_state_values
from curla_trainer.bag.reader import BagReader


@dataclass
class TopicSummary:
    """One topic as found in the file (counts are what is readable, not the metadata's)."""

    name: str
    type_name: str
    count: int
    qos: str


@dataclass
class EpisodeSummary:
    """One episode seen in the bag: from the status stream, plus the trainer's summary."""

    episode: int
    """The trainer's episode number (from its summary; the sim's episode id without one)."""
    evaluation: bool
    steps: int
    start_sim_s: float
    end_sim_s: float
    summary: dict = field(default_factory=dict)
    """The trainer's `/trainer/episode` JSON for it (empty when the run died mid-episode)."""
    worker: int = 0
    """The rollout worker whose episode it is (its status topic's /w<k>; 0 with one)."""
    run: int = 0
    """Which start of the graph recorded it (0, then 1 after a restart from a checkpoint,
    which redoes the episodes after it: both are in the bag)."""


@dataclass
class BagInfo:
    """Everything `curla bag info` prints."""

    path: str
    files: list[str]
    size_bytes: int
    message_count: int
    start_ns: int
    duration_s: float
    sim_start_s: float
    sim_end_s: float
    topics: list[TopicSummary]
    episodes: list[EpisodeSummary]
    warnings: list[str]

    def as_json(self) -> str:
        """The `--json` form."""
        return json.dumps(asdict(self), indent=2)


def bag_info(path) -> BagInfo:
    """Scan a bag once and summarize it."""
    reader = BagReader(path)
    meta_topics = reader.topics
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    first_log = last_log = None
    sim_lo = sim_hi = None
    # Keyed by (worker, run, sim episode id), as `analyze.read_steps` joins: each worker's
    # sim counts its own episodes, a restarted graph's sims count again from where the
    # checkpoint was (a run: sim time went back), and a summary names its worker and the
    # sim's id (`episode_summary`).
    episodes: dict[tuple[int, int, int], EpisodeSummary] = {}
    summaries: dict[tuple[int, int, int], dict] = {}
    runs = WorkerRuns()
    for msg, decoded in reader.scan(decode={topics.EPISODE}):
        counts[msg.topic] = counts.get(msg.topic, 0) + 1
        types[msg.topic] = msg.type_name
        first_log = msg.log_time_ns if first_log is None else min(first_log, msg.log_time_ns)
        last_log = msg.log_time_ns if last_log is None else max(last_log, msg.log_time_ns)
        if msg.publish_time_ns:
            sim_lo = msg.publish_time_ns if sim_lo is None else min(sim_lo, msg.publish_time_ns)
            sim_hi = msg.publish_time_ns if sim_hi is None else max(sim_hi, msg.publish_time_ns)
        worker, name = topics.worker_topic(msg.topic)
        if name == topics.STATUS and worker is not None:
            stamp, values = joint_state_values(msg.data)
            run = runs.status(worker, stamp)
            if 'episode' not in values:
                continue
            key = (worker, run, int(values['episode']))
            t = msg.publish_time_ns / 1e9
            ep = episodes.get(key)
            if ep is None:
                ep = episodes[key] = EpisodeSummary(
                    key[2], bool(values.get('eval', 0.0)), 0, t, t, worker=worker,
                    run=key[1])
            ep.steps += 1
            ep.end_sim_s = t
        elif msg.topic == topics.EPISODE and decoded is not None:
            parsed = episode_summary(decoded.data)
            if parsed is not None:
                worker = summary_worker(parsed[1])
                summaries[(worker, runs.of(worker), parsed[0])] = parsed[1]
    for key, data in summaries.items():
        if key not in episodes:
            episodes[key] = EpisodeSummary(key[2], bool(data.get('eval', False)), 0, 0.0, 0.0,
                                           worker=key[0], run=key[1])
        episodes[key].summary = data
        episodes[key].episode = _trainer_episode(data, key[2])
    topic_rows = []
    for name in sorted(set(counts) | set(meta_topics)):
        meta = meta_topics.get(name)
        qos = ''
        if meta is not None and meta.qos:
            q = meta.qos[0]
            qos = f'{q.reliability}/{q.durability}/{q.history}:{q.depth}'
        topic_rows.append(TopicSummary(
            name, types.get(name) or (meta.type_name if meta else ''), counts.get(name, 0), qos))
    return BagInfo(
        path=str(reader.path),
        files=[str(f) for f in reader.files],
        size_bytes=reader.size_bytes,
        message_count=sum(counts.values()),
        start_ns=first_log or 0,
        duration_s=((last_log - first_log) / 1e9) if first_log is not None else 0.0,
        sim_start_s=(sim_lo or 0) / 1e9,
        sim_end_s=(sim_hi or 0) / 1e9,
        topics=topic_rows,
        # the trainer's order in each run; those the run ended during last (no number)
        episodes=sorted(episodes.values(),
                        key=lambda e: (e.run, not e.summary, e.episode, e.worker)),
        warnings=list(reader.warnings),
    )


def _trainer_episode(summary: dict, sim_episode: int) -> int:
    """The trainer's episode number of a summary (the sim's id when it has none)."""
    try:
        return int(summary['episode'])
    except (KeyError, TypeError, ValueError):
        return sim_episode


def _size(n: int) -> str:
    for unit in ('B', 'KB', 'MB', 'GB'):
        if n < 1024 or unit == 'GB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024
    return f'{n:.1f} GB'


def format_info(info: BagInfo) -> str:
    """The human-readable `curla bag info` text."""
    lines = [
        f'bag:       {info.path}',
        f'files:     {", ".join(info.files)}',
        f'size:      {_size(info.size_bytes)}',
        f'messages:  {info.message_count}',
        f'duration:  {info.duration_s:.3f} s (receive time)',
        f'sim time:  {info.sim_start_s:.3f} .. {info.sim_end_s:.3f} s',
        'topics:',
    ]
    width = max([len(t.name) for t in info.topics] + [5])
    type_width = max([len(t.type_name) for t in info.topics] + [4])
    for t in info.topics:
        lines.append(f'  {t.name:<{width}}  {t.type_name:<{type_width}}  {t.count:>8}  {t.qos}')
    n_eval = sum(e.evaluation for e in info.episodes)
    workers = sorted({e.worker for e in info.episodes})
    lines.append(f'episodes:  {len(info.episodes)} ({n_eval} evaluation)'
                 + (f', workers {", ".join(map(str, workers))}' if len(workers) > 1 else ''))
    runs = len({e.run for e in info.episodes}) > 1
    for e in info.episodes:
        extra = "  (no summary: the sim's episode id; the run ended during it)"
        s = e.summary
        if s:
            parts = []
            for key in ('laps', 'avg_speed_kmh', 'return', 'termination'):
                if key in s:
                    value = s[key]
                    parts.append(f'{key}={value:.3f}' if isinstance(value, float)
                                 else f'{key}={value}')
            extra = '  ' + ' '.join(parts)
        kind = 'eval ' if e.evaluation else 'train'
        who = (f' w{e.worker}' if len(workers) > 1 else '') + (f' r{e.run}' if runs else '')
        lines.append(f'  {e.episode:>5}{who} {kind} states={e.steps:<6} '
                     f'sim {e.start_sim_s:.2f}-{e.end_sim_s:.2f} s{extra}')
    for w in info.warnings:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)
