"""TensorBoard EMA on hand-computed values; `curla plot` writes the figures."""

import json
import math

import numpy as np
import pytest

from curla_trainer.cli import main
from curla_trainer.episode import EpisodeRecord
from curla_trainer.metrics import MetricsWriter
from curla_trainer.plots import (
    FIGURES,
    PlotError,
    ema_tensorboard,
    eval_actions,
    load_run,
    plot_runs,
    series,
)

pytestmark = pytest.mark.unit


def test_ema_hand_computed():
    # w = 0.5: last 0.5, 1.25, 2.125; debias 0.5, 0.75, 0.875.
    got = ema_tensorboard([1.0, 2.0, 3.0], 0.5)
    np.testing.assert_allclose(got, [1.0, 5.0 / 3.0, 17.0 / 7.0], rtol=1e-12)


def test_ema_non_finite_pass_through_and_do_not_count():
    got = ema_tensorboard([1.0, math.nan, 3.0], 0.5)
    assert got[0] == 1.0 and math.isnan(got[1])
    assert got[2] == pytest.approx(1.75 / 0.75)


def test_ema_paper_weight():
    # First point is the value itself (debiased); a constant stays constant.
    np.testing.assert_allclose(ema_tensorboard([4.0] * 50), 4.0, rtol=1e-9)
    # Two points at 0.999: last = 0.001*0 then 0.000999*0 + 0.001*10 = 0.01;
    # debias 1 - 0.999**2 = 0.001999 -> 5.0025...
    assert ema_tensorboard([0.0, 10.0])[1] == pytest.approx(0.01 / 0.001999, rel=1e-9)
    assert ema_tensorboard([2.0, 5.0], 0.0).tolist() == [2.0, 5.0]
    with pytest.raises(PlotError):
        ema_tensorboard([1.0], 1.5)


def write_run(run_dir, agent, n_train=20, eval_every=5, config=True):
    run_dir.mkdir(parents=True)
    if config:
        (run_dir / 'config.json').write_text(json.dumps({'agent': agent, 'seed': 0}))
    episode = 0
    with MetricsWriter(run_dir / 'metrics.csv') as w:
        for t in range(n_train):
            for is_eval in (False, True) if (t + 1) % eval_every == 0 else (False,):
                w.write(EpisodeRecord(
                    episode=episode, train_episode=t + is_eval, agent=agent, stage=1,
                    evaluation=is_eval, laps=0.05 * t, distance_m=80.0 * t, time_s=10.0 + t,
                    avg_speed_kmh=3.6 * 8.0 * t / (10.0 + t), collisions=t % 2,
                    collisions_per_km=0.5, episode_return=float(t), steps=100,
                    termination='off_lane', seed=t, traffic=0, start_s=0.0))
                episode += 1


def test_plot_command_writes_the_figures(tmp_path, capsys):
    write_run(tmp_path / 'runs' / 'A', 'curla')
    write_run(tmp_path / 'runs' / 'B', 'sca', config=False)  # agent from metrics.csv
    out = tmp_path / 'figs'
    assert main(['plot', str(tmp_path / 'runs' / 'A'), str(tmp_path / 'runs' / 'B'),
                 '--out', str(out)]) == 0
    expected = sorted(spec.filename for spec in FIGURES)
    assert sorted(p.name for p in out.iterdir()) == expected
    for name in expected:
        assert (out / name).read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(capsys.readouterr().out.splitlines()) == len(expected)
    assert load_run(tmp_path / 'runs' / 'B').agent == 'sca'


def test_plot_skips_eval_figures_without_eval_episodes(tmp_path):
    write_run(tmp_path / 'A', 'onefold', n_train=4, eval_every=100)
    assert main(['plot', str(tmp_path / 'A')]) == 0
    names = sorted(p.name for p in (tmp_path / 'A' / 'figures').iterdir())
    assert names == sorted(s.filename for s in FIGURES if not s.evaluation)


def test_plot_of_a_non_run_is_one_line_error(tmp_path, capsys):
    assert main(['plot', str(tmp_path)]) == 1
    assert 'no metrics.csv' in capsys.readouterr().err


def test_a_run_with_both_evaluation_actions_gets_a_curve_per_action(tmp_path):
    run_dir = tmp_path / 'both'
    run_dir.mkdir()
    with MetricsWriter(run_dir / 'metrics.csv') as w:
        for episode, (is_eval, action) in enumerate(
                [(False, ''), (True, 'mean'), (True, 'expected')] * 3):
            w.write(EpisodeRecord(
                episode=episode, train_episode=episode // 3 + is_eval, agent='curla', stage=1,
                evaluation=is_eval, laps=0.1 if action == 'mean' else 0.2, distance_m=100.0,
                time_s=10.0, avg_speed_kmh=36.0, collisions=0, collisions_per_km=0.0,
                episode_return=1.0, steps=100, termination='off_lane', seed=episode,
                traffic=0, start_s=0.0, eval_action=action))
    run = load_run(run_dir)
    assert eval_actions(run) == ['mean', 'expected']
    spec = next(s for s in FIGURES if s.evaluation and s.field == 'laps')
    assert series(run, spec, 'mean')[1].tolist() == [0.1] * 3
    assert series(run, spec, 'expected')[0].tolist() == [1.0, 2.0, 3.0]
    assert len(series(run, spec)[0]) == 6
    written = plot_runs([run], tmp_path / 'figs')
    assert (tmp_path / 'figs' / spec.filename) in written
