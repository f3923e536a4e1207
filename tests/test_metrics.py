"""metrics.csv round trip, resume-safe appends, and TensorBoard scalars."""

import dataclasses

import pytest

from curla_trainer.episode import EpisodeRecord, Termination
from curla_trainer.metrics import (
    COLUMNS,
    MetricsError,
    MetricsWriter,
    TensorBoardLogger,
    read_records,
    truncate_after,
)

pytestmark = pytest.mark.unit


def make_record(i, **kw):
    base = dict(
        episode=i, train_episode=i - i // 11, agent='curla', stage=1 + (i >= 5),
        evaluation=i % 11 == 10,
        laps=0.1 * i + 1e-13, distance_m=123.456789012345 * i, time_s=1.0 / 3.0 + i,
        avg_speed_kmh=22.2 + i, collisions=i % 3, collisions_per_km=1.0 / 7.0,
        episode_return=-0.1 - i, steps=100 + i, termination=Termination.STOPPED, seed=5 + i,
        traffic=20, start_s=50.0 * i, wall_time_s=1.7e9 + 0.125 * i,
    )
    base.update(kw)
    return EpisodeRecord(**base)


def test_round_trip_compares_every_field(tmp_path):
    path = tmp_path / 'run' / 'metrics.csv'
    records = [make_record(i) for i in range(12)]
    records[3] = make_record(3, termination='laps_done', agent='a,b "q"')
    with MetricsWriter(path) as w:
        for r in records:
            w.write(r)
    back = read_records(path)
    assert len(back) == len(records)
    for a, b in zip(records, back, strict=True):
        for f in dataclasses.fields(EpisodeRecord):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            assert va == vb and type(va) is type(vb), f.name
    assert path.read_text().splitlines()[0] == ','.join(COLUMNS)


def test_append_on_resume_and_partial_line(tmp_path):
    path = tmp_path / 'metrics.csv'
    with MetricsWriter(path) as w:
        w.write(make_record(0))
        w.write(make_record(1))
    with path.open('a') as f:
        f.write('2,2,curla,1,0,0.2')  # a crash mid-row
    assert [r.episode for r in read_records(path)] == [0, 1]
    with MetricsWriter(path) as w:  # resume: header kept, partial row dropped
        w.write(make_record(2))
    assert [r.episode for r in read_records(path)] == [0, 1, 2]
    assert [ln.startswith('episode,') for ln in path.read_text().splitlines()].count(True) == 1


def test_truncate_after(tmp_path):
    path = tmp_path / 'metrics.csv'
    with MetricsWriter(path) as w:
        for i in range(5):
            w.write(make_record(i))
    assert truncate_after(path, 3) == 2
    assert [r.episode for r in read_records(path)] == [0, 1, 2]
    assert truncate_after(path, 3) == 0
    assert truncate_after(tmp_path / 'none.csv', 3) == 0


def test_other_columns_refused(tmp_path):
    path = tmp_path / 'metrics.csv'
    path.write_text('episode,laps\n0,1.0\n')
    with pytest.raises(MetricsError, match='differ'):
        MetricsWriter(path)
    with pytest.raises(MetricsError, match='missing columns'):
        read_records(path)
    with pytest.raises(MetricsError, match='no such'):
        read_records(tmp_path / 'absent.csv')


def test_tensorboard_scalars(tmp_path):
    import torch

    torch.set_num_threads(1)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tb = TensorBoardLogger(tmp_path / 'tb')
    tb.log(make_record(0, laps=0.25))
    tb.log(make_record(10, laps=1.5))  # an evaluation episode (10 % 11 == 10)
    tb.close()
    acc = EventAccumulator(str(tmp_path / 'tb'))
    acc.Reload()
    train = acc.Scalars('train/laps')
    assert [(e.step, e.value) for e in train] == [(0, 0.25)]
    ev = acc.Scalars('eval/laps')
    assert [(e.step, e.value) for e in ev] == [(10, 1.5)]


REPO = __import__('pathlib').Path(__file__).resolve().parents[1]
PUBLISHED = sorted((REPO / 'docs' / 'results').rglob('metrics.csv'))


@pytest.mark.parametrize('path', PUBLISHED, ids=lambda p: str(p.relative_to(REPO)))
def test_published_metrics_read_and_plot(path, tmp_path):
    from curla_trainer.plots import FIGURES, load_run, series

    header = path.read_text().splitlines()[0].split(',')
    records = read_records(path)
    assert records
    if 'worker' not in header:  # written before the column: every row is worker 0
        assert all(r.worker == 0 for r in records)
    run = load_run(path.parent)
    assert run.records == records
    for spec in FIGURES:
        x, _ = series(run, spec)
        assert (x[1:] >= x[:-1]).all()


def test_some_published_metrics_are_from_before_the_worker_column():
    # The study's files were written before the column; they keep the old read path tested.
    assert any('worker' not in p.read_text().splitlines()[0].split(',') for p in PUBLISHED)


def test_appending_to_a_file_without_the_later_columns_upgrades_it(tmp_path):
    path = tmp_path / 'metrics.csv'
    with MetricsWriter(path) as w:
        w.write(make_record(0, total_steps=100, eval_action='', contact_steps=2, worker=0))
    header, row = path.read_text().splitlines()
    old = len(COLUMNS) - 2  # a file from before contact_steps and worker
    path.write_text(','.join(header.split(',')[:old]) + '\n'
                    + ','.join(row.split(',')[:old]) + '\n')
    with MetricsWriter(path) as w:  # a resumed run of the new code appends to it
        w.write(make_record(1, worker=0))
    assert path.read_text().splitlines()[0] == ','.join(COLUMNS)
    back = read_records(path)
    assert [(r.episode, r.contact_steps, r.worker) for r in back] == [(0, 0, 0), (1, 0, 0)]
    # other columns are still refused
    bad = tmp_path / 'bad.csv'
    bad.write_text('episode,laps\n0,0.5\n')
    with pytest.raises(MetricsError, match='differ from this code version'):
        MetricsWriter(bad)


def test_truncate_drops_the_lost_episodes_too(tmp_path):
    path = tmp_path / 'metrics.csv'
    with MetricsWriter(path) as w:
        for i in (1, 0, 3, 2, 4):  # several workers: rows in the order episodes ended
            w.write(make_record(i, worker=i % 2))
    assert truncate_after(path, 4, drop=[0]) == 2
    assert [(r.episode, r.worker) for r in read_records(path)] == [(1, 1), (3, 1), (2, 0)]
