"""bench/screen.py --report: the learning goals read off a screen's files."""

import json
from pathlib import Path

import pytest

from curla_trainer.metrics import MetricsWriter
from tests.bench_module import bench_module
from tests.test_metrics import make_record

pytestmark = pytest.mark.unit

screen = bench_module('screen')


def write_seed(seed_dir: Path, eval_laps: list[float], final_empty: float | None = None):
    with MetricsWriter(seed_dir / 'metrics.csv') as writer:
        for i, laps in enumerate(eval_laps):
            writer.write(make_record(2 * i, evaluation=False, laps=0.1, total_steps=1000 * i))
            writer.write(make_record(2 * i + 1, evaluation=True, laps=laps, avg_speed_kmh=50.0,
                                     total_steps=1000 * i + 500, wall_time_s=10.0 * i))
    if final_empty is not None:
        (seed_dir / 'eval_empty.json').write_text(json.dumps(
            {'laps_mean': final_empty, 'avg_speed_kmh_mean': 56.0,
             'collisions_per_km_mean': 0.0}))


def test_first_lap_and_stability_follow_the_evaluations(tmp_path):
    write_seed(tmp_path / 'a' / 'seed0', [0.3, 1.2, 3.0, 2.5, 3.0], final_empty=3.0)
    write_seed(tmp_path / 'a' / 'seed1', [0.3, 3.0, 1.9, 3.0])
    write_seed(tmp_path / 'a' / 'seed2', [0.3, 0.4])
    rows = {k: screen.seed_row(tmp_path / 'a' / f'seed{k}') for k in range(3)}
    assert rows[0]['first_lap_steps'] == 1500 and rows[0]['stable']
    assert rows[0]['final'] == {'empty': (3.0, 56.0, 0.0)}
    assert rows[1]['first_lap_steps'] == 1500 and not rows[1]['stable']  # 1.9 after a cap
    assert rows[2]['first_lap_steps'] is None and not rows[2]['stable']   # never capped
    table = screen.report(tmp_path, ['a']).splitlines()
    assert len(table) == 2 + 3
    assert table[2].startswith('| a | 0 | 4,500 | 1,500 (0.2 min) |') and '| yes |' in table[2]
    assert '3.00 (56) / - /' in table[2] and '| never |' in table[4]


def test_a_continued_seed_is_a_copy_with_the_new_arms_overrides(tmp_path):
    import yaml

    source, run_dir = tmp_path / 'a-s0', tmp_path / 'b-s0'
    (source / 'checkpoints').mkdir(parents=True)
    (source / 'checkpoints' / 'agent.pt').write_bytes(b'weights')
    (source / 'trainer_state.json').write_text('{}')
    (source / 'tb').mkdir()
    (source / 'params.yaml').write_text(yaml.safe_dump(
        {'curla_trainer': {'ros__parameters': {'end_on_collision': False, 'seed': 0}},
         'curla_agent': {'ros__parameters': {'bound_coef': 0.1}}}))
    screen.continue_run(source, run_dir, {'curla_trainer': {'end_on_collision': True}})
    params = yaml.safe_load((run_dir / 'params.yaml').read_text())
    assert params['curla_trainer']['ros__parameters'] == {'end_on_collision': True, 'seed': 0}
    assert params['curla_agent']['ros__parameters'] == {'bound_coef': 0.1}
    assert (run_dir / 'checkpoints' / 'agent.pt').read_bytes() == b'weights'
    assert not (run_dir / 'tb').exists()
    with pytest.raises(screen.ConfigError, match='nothing to continue from'):
        screen.continue_run(tmp_path / 'missing', tmp_path / 'c-s0', {})


def test_a_seed_trained_to_the_budget_and_copied_is_not_resumed_again(tmp_path, monkeypatch,
                                                                     capsys):
    import argparse

    run_dir, out = tmp_path / 'runs' / 'a-s0', tmp_path / 'out' / 'a' / 'seed0'
    run_dir.mkdir(parents=True)
    out.mkdir(parents=True)
    from curla_trainer.curriculum import Curriculum, CurriculumConfig

    cur = Curriculum.from_name('curla', CurriculumConfig(total_steps=500))
    cur.report(0, False, 0.0, steps=500)
    (run_dir / 'trainer_state.json').write_text(cur.to_json())
    (out / 'metrics.csv').write_text('copied\n')
    calls = []
    monkeypatch.setattr(screen.subprocess, 'call', lambda cmd, **kw: calls.append(cmd) or 0)
    args = argparse.Namespace(arm='a', runs_dir=str(tmp_path / 'runs'), out=str(tmp_path / 'out'),
                              total_steps=500, final_eval=False, continue_from=None,
                              graph=False)
    assert screen.run_seed(args, 0) == 0
    assert calls == [] and (out / 'metrics.csv').read_text() == 'copied\n'
    args.total_steps = 600  # a larger budget resumes it, and says past its switch is stage 2
    (run_dir / 'metrics.csv').write_text('resumed\n')
    (run_dir / 'params.yaml').write_text(
        'curla_trainer:\n  ros__parameters:\n    switch_step: 500\n')
    args.graph = True  # through the graph: the nodes as processes, no bag
    assert screen.run_seed(args, 0) == 0
    assert '--resume' in calls[0] and (out / 'metrics.csv').read_text() == 'resumed\n'
    assert '--no-bag' in calls[0] and '--in-process' not in calls[0]
    assert 'its curriculum switch stays at 500' in capsys.readouterr().out
    assert screen.trained_steps(tmp_path / 'nowhere') == 0


def test_a_screen_arm_may_name_a_ppo_preset_as_a_study_arm_does(tmp_path):
    from curla_trainer.launch import ppo_presets

    arms = tmp_path / 'arms.yaml'
    arms.write_text('t:\n  ppo: tuned\n  curla_trainer:\n    end_on_collision: true\n')
    params = screen.arm_params('t', arms)
    agent = params['curla_agent']['ros__parameters']
    assert {k: agent[k] for k in ppo_presets()['tuned']} == ppo_presets()['tuned']
    assert params['curla_trainer']['ros__parameters']['end_on_collision'] is True


def test_a_seeds_steps_are_its_most_not_its_last_rows(tmp_path):
    # With several workers an evaluation that began before the budget's end can be the
    # last row written, stamped with the steps at its start.
    with MetricsWriter(tmp_path / 'metrics.csv') as writer:
        writer.write(make_record(0, evaluation=False, laps=0.1, total_steps=25_000))
        writer.write(make_record(1, evaluation=True, laps=3.0, total_steps=19_975))
    assert screen.seed_row(tmp_path)['steps'] == 25_000


def test_stage2_training_windows_count_collisions_per_km_and_the_endings(tmp_path):
    from curla_trainer.episode import Termination

    seed_dir = tmp_path / 'a' / 'seed0'
    rows = [  # (stage, evaluation, steps, total_steps at its end, km, collisions, ending)
        (1, False, 1000, 1000, 5.0, 0, Termination.LAPS_DONE),
        (2, False, 400, 1400, 2.0, 1, Termination.COLLISION),
        (2, True, 900, 1400, 4.0, 7, Termination.LAPS_DONE),  # evaluations left out
        (2, False, 500, 1900, 3.0, 0, Termination.OFF_LANE),
        (2, False, 300, 2200, 1.0, 1, Termination.COLLISION),
        (2, False, 100, 2300, 0.0, 0, Termination.STOPPED),
    ]
    with MetricsWriter(seed_dir / 'metrics.csv') as writer:
        for i, (stage, ev, steps, total, km, hits, end) in enumerate(rows):
            writer.write(make_record(i, stage=stage, evaluation=ev, steps=steps,
                                     total_steps=total, distance_m=1000.0 * km,
                                     time_s=km * 100.0, laps=km / 2, collisions=hits,
                                     termination=end))
    w = screen.traffic_windows(seed_dir, width=500)
    assert [(x['from_steps'], x['to_steps'], x['episodes']) for x in w] == [
        (1000, 1500, 1), (1500, 2000, 1), (2000, 2500, 2)]
    assert w[0]['collisions_per_km'] == 0.5 and w[0]['collision'] == 1
    assert w[1]['off_lane'] == 1 and w[1]['collisions_per_km'] == 0.0
    assert w[2]['kmh'] == pytest.approx(36.0) and w[2]['laps'] == 0.25
    assert w[2]['stopped'] == 1 and w[2]['collisions_per_km'] == 1.0
    table = screen.windows_report(tmp_path, ['a'], width=500).splitlines()
    assert table[2] == '| a | 0 | 1-2k | 1 | 1.00 | 36 | 0.50 | 0 / 1 / 0 |'
