"""`curla bag info` / `analyze`: the bag alone gives back the live episode records."""

import dataclasses
import json
import subprocess
import sys
from dataclasses import fields

import pytest

from curla_sim.ros import topics
from curla_trainer.bag.analyze import analyze_bag
from curla_trainer.bag.info import bag_info, format_info
from curla_trainer.bag.synthetic import synthetic_run, write_run_bag
from curla_trainer.episode import EpisodeRecord, Termination
from curla_trainer.metrics import MetricsWriter, read_records


@pytest.fixture(scope='module')
def run(tmp_path_factory):
    steps, records, summaries = synthetic_run()
    bag = write_run_bag(tmp_path_factory.mktemp('bags') / 'run', steps, summaries)
    return bag, steps, records


@pytest.mark.unit
def test_synthetic_stream_covers_each_ending(run):
    # hand-checked against the profiles in curla_trainer.bag.synthetic: the data mean it
    _, _, records = run
    assert [r.termination for r in records] == [
        Termination.OFF_LANE, Termination.LAPS_DONE, Termination.STOPPED]
    assert [r.collisions for r in records] == [2, 0, 1]  # steps 10-11 are one contact
    assert records[1].steps == 44 and records[1].evaluation
    # below 1 km/h from step 29 (0.5 km/h); 5 s at 20 Hz later is step 129
    assert records[2].steps == 129


@pytest.mark.unit
def test_analyze_equals_live_records_every_field(run):
    bag, _, live = run
    analyses, warnings = analyze_bag(bag)
    assert warnings == []
    assert len(analyses) == 4
    for a, want in zip(analyses[:3], live, strict=True):
        assert a.complete and a.done_matches
        for f in fields(EpisodeRecord):
            assert getattr(a.record, f.name) == getattr(want, f.name), f.name
    killed = analyses[3]
    assert not killed.complete and killed.record.termination is Termination.ABORTED
    assert killed.record.steps == 24 and len(killed.steps) == 25


def _analyze_against(bag, records, path, *extra):
    """Write `records` to metrics file `path`; `curla bag analyze BAG --compare path`."""
    with MetricsWriter(path) as writer:
        for record in records:
            writer.write(record)
    return subprocess.run(
        [sys.executable, '-m', 'curla_trainer.cli', 'bag', 'analyze', str(bag), *extra,
         '--compare', str(path)], capture_output=True, text=True)


@pytest.mark.unit
def test_analyze_equals_metrics_csv_round_trip(run, tmp_path):
    # the live side writes metrics.csv; `curla bag analyze --compare` must agree with it
    bag, _, live = run
    out = _analyze_against(bag, live, tmp_path / 'metrics.csv', '--json',
                           '--out', str(tmp_path / 'an'))
    assert out.returncode == 0, out.stderr
    assert 'compared 3 episodes' in out.stderr and ': 0 differ' in out.stderr
    rows = json.loads(out.stdout)
    assert [r['termination'] for r in rows] == ['off_lane', 'laps_done', 'stopped', 'aborted']
    assert read_records(tmp_path / 'an' / 'bag_metrics.csv')[:3] == live
    # default plots: the last training (3, killed) and the last evaluation episode (1)
    pngs = sorted(p.name for p in (tmp_path / 'an').glob('*.png'))
    assert pngs == ['episode_00001_timeline.png', 'episode_00001_trajectory.png',
                    'episode_00003_timeline.png', 'episode_00003_trajectory.png']
    for name in pngs:
        assert (tmp_path / 'an' / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'

    # a changed live value is reported and fails the command
    live[0].laps += 0.5
    tampered = tmp_path / 'tampered.csv'
    with MetricsWriter(tampered) as writer:
        for record in live:
            writer.write(record)
    live[0].laps -= 0.5
    out = subprocess.run(
        [sys.executable, '-m', 'curla_trainer.cli', 'bag', 'analyze', str(bag),
         '--compare', str(tampered)], capture_output=True, text=True)
    assert out.returncode == 1 and 'episode 0 differs' in out.stderr and 'laps' in out.stderr


@pytest.mark.unit
def test_info_counts_and_episodes(run):
    bag, steps, live = run
    info = bag_info(bag)
    counts = {t.name: t.count for t in info.topics}
    n = len(steps)
    assert counts == {topics.STATUS: n, topics.REWARD: n, topics.IMAGE: n, topics.CLOCK: n,
                      topics.EPISODE: 3}
    assert info.message_count == 4 * n + 3
    assert [e.episode for e in info.episodes] == [0, 1, 2, 3]
    assert [e.evaluation for e in info.episodes] == [False, True, False, False]
    assert [e.steps for e in info.episodes] == [r.steps + 1 for r in live] + [25]
    assert info.episodes[1].summary['termination'] == 'laps_done'
    assert info.episodes[3].summary == {}
    assert info.sim_start_s == 1.0
    assert info.sim_end_s == pytest.approx(1.0 + (n - 1) * 0.05)
    types = {t.name: t.type_name for t in info.topics}
    assert types[topics.EPISODE] == 'std_msgs/msg/String'
    qos = {t.name: t.qos for t in info.topics}
    assert qos[topics.EPISODE] == 'reliable/transient_local/keep_last:1'
    text = subprocess.run([sys.executable, '-m', 'curla_trainer.cli', 'bag', 'info', str(bag)],
                          capture_output=True, text=True, check=True).stdout
    assert 'episodes:  4 (1 evaluation)' in text and 'termination=laps_done' in text


@pytest.mark.unit
def test_info_of_a_bag_of_two_workers_lists_each_workers_episodes(tmp_path):
    # The workers' sims count their own episodes on the same stamps: an episode is a
    # worker's sim episode, numbered by the trainer's summary where there is one.
    from curla_trainer.bag.synthetic import worker_runs, write_workers_bag

    streams, live = worker_runs(2)
    info = bag_info(write_workers_bag(tmp_path / 'w', streams))
    done = [e for e in info.episodes if e.summary]
    assert [(e.episode, e.worker) for e in done] == [(r.episode, r.worker) for r in live]
    assert [e.steps for e in done] == [r.steps + 1 for r in live]
    killed = [(e.worker, e.steps) for e in info.episodes if not e.summary]
    assert killed == [(0, 25), (1, 25)]
    text = format_info(info)
    assert 'episodes:  8 (2 evaluation), workers 0, 1' in text, text
    assert '    0 w1 train' in text and '    2 w1 eval ' in text, text
    assert text.splitlines()[-1].startswith('      3 w1 train states=25 '), text


@pytest.mark.unit
def test_analyze_skips_an_episode_the_trainer_restarted():
    # The trainer restarted its first episode (step 0 unanswered): the sim counted one
    # episode more, the bag holds that lone step 0, and no summary or metrics row exists
    # for it. Summaries carry `sim_episode`, so the records still pair up.
    from curla_trainer.bag.analyze import Step, analyze_steps

    steps, live, summaries = synthetic_run()
    shifted = []
    for s in steps:
        status = {**s['status'], 'episode': s['status']['episode'] + 1}
        reward = {**s['reward'], 'episode': s['reward']['episode'] + 1}
        shifted.append(Step(s['ns'], status, reward))
    lone = {**steps[0]['status'], 'episode': 0.0}
    abandoned = Step(steps[0]['ns'] - 50_000_000, lone,
                     {'reward': 0.0, 'done': 0.0, 'episode': 0.0, 'step': 0.0})
    by_sim = {rec.episode + 1: {**rec.as_row(), 'sim_episode': rec.episode + 1}
              for _, rec in summaries}
    analyses = analyze_steps([abandoned, *shifted], by_sim)
    assert len(analyses) == 4          # 3 finished + the killed last one; the lone step 0 gone
    for a, want in zip(analyses[:3], live, strict=True):
        assert a.complete and a.record == want
    assert not analyses[3].complete and analyses[3].record.episode == 4  # no summary: sim id
    # Without summaries nothing tells a restart from an episode: every group is kept.
    assert len(analyze_steps([abandoned, *shifted], {})) == 5


@pytest.mark.unit
def test_an_episode_with_a_gap_in_its_states_is_not_complete(tmp_path):
    # A recorder restarted during an episode records its tail only, or misses its middle:
    # the tracker may still reach the end, but the record would be of part of it.
    steps, _, summaries = synthetic_run()
    gap = [s for s in steps if not (s['episode'] == 1 and 10 <= s['status']['step'] < 20)]
    analyses, _ = analyze_bag(write_run_bag(tmp_path / 'gap', gap, summaries))
    assert [a.complete for a in analyses] == [True, False, True, False]
    assert analyses[1].record.termination is Termination.LAPS_DONE  # reached, yet not whole


@pytest.mark.unit
def test_a_bag_of_two_workers_gives_each_workers_records_merged_as_metrics_csv(tmp_path):
    # `curla train --workers 2`: each worker's status and reward under /w<k>, on the same
    # stamps and sim episode ids; the trainer numbered worker 1's first episode 0.
    from curla_trainer.bag.synthetic import worker_runs, write_workers_bag

    streams, live = worker_runs(2)
    bag = write_workers_bag(tmp_path / 'w', streams)
    analyses, warnings = analyze_bag(bag)
    assert warnings == []
    done = [a for a in analyses if a.complete]
    assert [a.record for a in done] == live           # every field, in the run's order
    assert [(a.record.episode, a.record.worker) for a in done] == [
        (0, 1), (1, 0), (2, 1), (3, 0), (4, 1), (5, 0)]
    # each worker's killed last episode (no summary) comes after, worker by worker
    killed = analyses[len(done):]
    assert [(a.record.worker, a.complete, len(a.steps)) for a in killed] == [
        (0, False, 25), (1, False, 25)]
    out = _analyze_against(bag, live, tmp_path / 'metrics.csv')
    assert out.returncode == 0, out.stderr
    assert 'compared 6 episodes' in out.stderr and ': 0 differ' in out.stderr
    assert out.stdout.splitlines()[0].split()[:2] == ['ep', 'w']   # a worker column
    # a row of the wrong worker is a mismatch
    swapped = [dataclasses.replace(r, worker=1 - r.worker) if r.episode == 3 else r
               for r in live]
    out = _analyze_against(bag, swapped, tmp_path / 'swapped.csv')
    assert out.returncode == 1 and 'episode 3 differs' in out.stderr and 'worker' in out.stderr
