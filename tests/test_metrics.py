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
