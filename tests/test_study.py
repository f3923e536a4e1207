"""`curla study`: the table's figures and statistics on a synthetic study tree, the figures,
the arms, and (slow) one tiny `study run` end to end."""

import json

import numpy as np
import pytest

from curla_trainer import launch, study
from curla_trainer.cli import main
from curla_trainer.episode import EpisodeRecord
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import MetricsWriter

# A synthetic run: 10 training episodes of 100 steps (T = 1000), stage 2 from the 5th; an
# evaluation round (clip(mean), then E[clip(a)]) after every 2nd training episode.
T, EP_STEPS, SWITCH = 1000, 100, 4
PNG = b'\x89PNG\r\n\x1a\n'


def record(episode, train_episode, total_steps, stage, eval_action='', laps=0.0, kmh=0.0,
           distance_m=0.0, collisions=0, contact_steps=0, wall=0.0, traffic=0):
    return EpisodeRecord(
        episode=episode, train_episode=train_episode, agent='x', stage=stage,
        evaluation=bool(eval_action), laps=laps, distance_m=distance_m, time_s=10.0,
        avg_speed_kmh=kmh, collisions=collisions, collisions_per_km=0.0, episode_return=0.0,
        steps=EP_STEPS - 1, termination='step_cap', seed=episode, traffic=traffic,
        start_s=0.0, wall_time_s=wall, total_steps=total_steps, eval_action=eval_action,
        contact_steps=contact_steps)


def write_seed(root, agent, seed, train_laps, eval_mean, eval_expected, arm='paper',
               first_lap_round=None, final_laps=0.5):
    """One seed directory; late rows carry the given values, early rows something else.

    Training rows ending at >= 900 steps have `train_laps` laps at 10 x that km/h; the
    last evaluation round (at 1000 steps) has `eval_mean` / `eval_expected` laps, earlier
    rounds 0.01 (round `first_lap_round`'s E[clip(a)] row: 1.2 laps). Stage-2 training
    episodes: 500 m, 1 collision and 10 states in contact each (stage 1: 5 and 50,
    which must not count). Each row ends 60 s after the one before, from t = 1000 s.
    """
    path = study.seed_dir(root, arm, agent, seed)
    path.mkdir(parents=True)
    rows, episode, wall = [], 0, 1000.0
    for i in range(T // EP_STEPS):
        steps = (i + 1) * EP_STEPS
        stage = 1 if i < SWITCH else 2
        late = steps >= 900
        rows.append(record(
            episode, i, steps, stage, laps=train_laps if late else 0.1,
            kmh=10 * train_laps if late else 1.0, distance_m=500.0,
            collisions=1 if stage == 2 else 5, contact_steps=10 if stage == 2 else 50,
            wall=wall, traffic=20))
        episode, wall = episode + 1, wall + 60.0
        if (i + 1) % 2 == 0:
            round_index = (i + 1) // 2 - 1
            for action, value in (('mean', eval_mean), ('expected', eval_expected)):
                laps = value if steps == T else 0.01
                if action == 'expected' and round_index == first_lap_round:
                    laps = 1.2
                rows.append(record(episode, i + 1, steps, stage, action, laps=laps,
                                   kmh=100 * laps, wall=wall, traffic=20))
                episode, wall = episode + 1, wall + 60.0
    with MetricsWriter(path / 'metrics.csv') as w:
        for r in rows:
            w.write(r)
    (path / 'config.json').write_text(json.dumps({'agent': agent, 'arm': arm, 'seed': seed}))
    parts = {p.name: {'laps_mean': final_laps, 'avg_speed_kmh_mean': 40.0,
                      'collisions_per_km_mean': 3.0} for p in study.FINAL_PARTS}
    (path / 'final_eval.json').write_text(json.dumps({'parts': parts}))
    return path


@pytest.fixture
def tree(tmp_path):
    root = tmp_path / 'study'
    for seed in range(3):
        # sca: three identical seeds; onefold: distinct; curla: 1, 2, 3.
        write_seed(root, 'sca', seed, 0.5, 0.2, 0.3)
        write_seed(root, 'onefold', seed, 0.4 + 0.1 * seed, 0.1, 0.2 * seed,
                   first_lap_round=seed)
        write_seed(root, 'curla', seed, 1.0 + seed, 0.3, 1.0 + seed, first_lap_round=1,
                   final_laps=float(seed))
    return root


@pytest.mark.unit
def test_seed_figures_hand_computed(tree):
    runs = study.load_study(tree)
    assert [(r.agent, r.seed) for r in runs][:4] == [
        ('sca', 0), ('sca', 1), ('sca', 2), ('onefold', 0)]
    curla1 = next(r for r in runs if r.agent == 'curla' and r.seed == 1)
    figs = study.seed_figures(curla1)
    assert figs['training_steps'] == T
    assert figs['train_laps'] == 2.0 and figs['train_kmh'] == 20.0     # rows at 900, 1000
    assert figs['eval_laps_mean'] == 0.3 and figs['eval_laps_expected'] == 2.0
    assert figs['eval_kmh_expected'] == pytest.approx(200.0)
    # Stage 2: 6 episodes x (1 collision, 500 m, 10 of 100 states in contact).
    assert figs['traffic_collisions_per_km'] == pytest.approx(6 / 3.0)
    assert figs['traffic_contact_share'] == pytest.approx(60 / 600)
    # Round 1 (after the 4th training episode, at 400 steps): its E[clip(a)] row is the
    # 7th row (4 training + 2 of round 0 + mean of round 1 before it): 7 x 60 s after row 0.
    assert figs['steps_to_lap_expected'] == 400.0
    assert figs['hours_to_lap_expected'] == pytest.approx(7 * 60 / 3600)
    assert figs['steps_to_lap_mean'] is None and figs['hours_to_lap_mean'] is None
    assert figs['final_lap_empty_laps'] == 1.0 and figs['final_lap_traffic_cpk'] == 3.0
    assert 'final_oval_cpk' not in figs


@pytest.mark.unit
def test_table_means_and_intervals(tree):
    table = study.study_table(study.load_study(tree))
    sca, onefold, curla = (table['paper'][a] for a in ('sca', 'onefold', 'curla'))
    # Three identical seeds: the interval is a point.
    assert sca['train_laps'].mean == pytest.approx(0.5)
    assert sca['train_laps'].ci == pytest.approx((0.5, 0.5))
    assert sca['train_laps'].values == {0: 0.5, 1: 0.5, 2: 0.5}
    # [1, 2, 3]: mean 2 exactly, the interval inside [1, 3] around it.
    stat = curla['train_laps']
    assert stat.mean == 2.0
    lo, hi = stat.ci
    assert 1.0 <= lo < 2.0 < hi <= 3.0
    assert stat.iqm is None and stat.n == 3
    assert curla['final_lap_empty_laps'].mean == 1.0        # final laps 0, 1, 2
    # [0, 0.2, 0.4] evaluation laps of onefold's E[clip(a)]; first laps at 200/400/600 steps.
    assert onefold['eval_laps_expected'].mean == pytest.approx(0.2)
    assert onefold['steps_to_lap_expected'].mean == pytest.approx(400.0)
    assert onefold['steps_to_lap_mean'].mean is None and onefold['steps_to_lap_mean'].n == 0
    # The bootstrap is seeded: the same table every time.
    again = study.study_table(study.load_study(tree))
    assert again['paper']['curla']['train_laps'].ci == stat.ci


@pytest.mark.unit
def test_bootstrap_and_iqm_by_hand():
    assert study.iqm([100.0, 1.0, 3.0, 2.0, 4.0]) == 3.0     # drop 1 and 100: mean(2, 3, 4)
    assert study.iqm([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]) == 4.5  # drop 2 at each end
    assert study.iqm([7.0]) == 7.0
    lo, hi = study.bootstrap_ci([1.0, 2.0, 3.0])
    assert (lo, hi) == study.bootstrap_ci([1.0, 2.0, 3.0])
    assert 1.0 <= lo < 2.0 < hi <= 3.0
    assert study.bootstrap_ci([4.0]) == (4.0, 4.0)
    five = study.summarize_values({0: 1.0, 1: 2.0, 2: 3.0, 3: 4.0, 4: 100.0, 5: None})
    assert five.iqm == 3.0 and five.mean == 22.0 and five.n == 5
    assert five.as_dict()['seeds']['5'] is None


@pytest.mark.unit
def test_report_prints_the_table_and_draws_the_figures(tree, tmp_path, capsys):
    md, js = tmp_path / 'table.md', tmp_path / 'table.json'
    assert main(['study', 'report', str(tree), '--markdown', str(md), '--json', str(js)]) == 0
    out = capsys.readouterr().out
    text = md.read_text()
    assert text in out
    assert '| CuRLA | ' in text and '| CuRLA, paper | 0.3 |  | 6 |  | 1.5 | 22 |' in text
    assert '| training laps | CuRLA | 1.5 | 2.000 | [' in text
    assert '0: 1.000, 1: 2.000, 2: 3.000 |' in text
    assert 'never' in text
    data = json.loads(js.read_text())
    assert data['arms']['paper']['sca']['train_laps']['ci95'] == pytest.approx([0.5, 0.5])
    assert data['paper']['onefold']['eval_kmh_mean'] == 5.0
    pngs = sorted((tree / 'figures' / 'paper').iterdir())
    assert len(pngs) == len(study.CURVES) * len(study.X_AXES) == 14
    assert all(p.read_bytes()[:8] == PNG for p in pngs)


@pytest.mark.unit
def test_band_is_the_mean_and_range_over_the_common_x():
    a = (np.array([0.0, 10.0]), np.array([0.0, 10.0]))
    b = (np.array([0.0, 5.0]), np.array([2.0, 2.0]))
    grid, mean, low, high = study.band([a, b], points=3)
    assert grid.tolist() == [0.0, 2.5, 5.0]
    assert mean.tolist() == [1.0, 2.25, 3.5] and low.tolist() == [0.0, 2.0, 2.0]
    assert high.tolist() == [2.0, 2.5, 5.0]


@pytest.mark.unit
def test_arms_refuse_protocol_keys_and_other_nodes(tmp_path):
    assert study.load_arms()['paper'] == {}
    bad = tmp_path / 'arms.yaml'
    bad.write_text('fast:\n  curla_trainer:\n    total_steps: 10\n')
    with pytest.raises(ConfigError, match='total_steps'):
        study.load_arms(bad)
    bad.write_text('x:\n  curla_encoder:\n    threads: 2\n')
    with pytest.raises(ConfigError, match='curla_encoder'):
        study.load_arms(bad)
    bad.write_text('x:\n  curla_sim:\n    track: oval\n')  # the sim, but not the protocol
    with pytest.raises(ConfigError, match='track'):
        study.load_arms(bad)
    good = tmp_path / 'good.yaml'
    good.write_text('paper: {}\ntuned:\n  curla_agent:\n    initial_std: 1.0\n'
                    '  curla_sim:\n    use_brake: true\n')
    params = study.study_params('sca', 4, 1000, tmp_path / 'run', 'tuned', good)
    agent = params['curla_agent']['ros__parameters']
    trainer = params['curla_trainer']['ros__parameters']
    assert agent['initial_std'] == 1.0 and agent['seed'] == 4
    assert params['curla_sim']['ros__parameters']['use_brake'] is True
    assert trainer['eval_actions'] == ['mean', 'expected'] and trainer['eval_every'] == 10
    assert trainer['switch_fraction'] == pytest.approx(1500 / 3500)
    assert trainer['total_steps'] == 1000 and trainer['agent'] == 'sca'
    with pytest.raises(ConfigError, match='unknown arm'):
        study.study_params('sca', 4, 1000, tmp_path / 'run', 'nope', good)
    bad.write_text('x:\n  ppo: fastest\n')
    with pytest.raises(ConfigError, match="PPO preset 'fastest'"):
        study.load_arms(bad)


def test_the_tuned_arm_is_the_tuned_preset_the_study_ran(tmp_path):
    params = study.study_params('curla', 1, 2000, tmp_path / 'run', 'tuned')
    agent = params['curla_agent']['ros__parameters']
    preset = launch.ppo_presets()['tuned']
    # The preset has gained eval_ema, obs_stack and anchor_coef, and a larger bound_coef,
    # since the study's runs; the arm keeps what they ran.
    later = ('eval_ema', 'obs_stack', 'bound_coef', 'anchor_coef')
    ran = {k: v for k, v in preset.items() if k not in later}
    assert ran and {k: agent[k] for k in ran} == ran
    assert agent.get('eval_ema', 0.0) == 0.0 and preset['eval_ema'] == 0.99
    assert agent.get('obs_stack', 1) == 1 and preset['obs_stack'] == 2
    assert agent['bound_coef'] == 0.1 and preset['bound_coef'] == 0.5
    assert agent.get('anchor_coef', 0.0) == 0.0 and preset['anchor_coef'] == 1.0
    # An arm's own overrides come after the preset's.
    arms = tmp_path / 'arms.yaml'
    arms.write_text('t:\n  ppo: tuned\n  curla_agent:\n    max_grad_norm: 1.0\n')
    agent = study.study_params('sca', 1, 2000, tmp_path / 'r2', 't', arms)[
        'curla_agent']['ros__parameters']
    assert agent['max_grad_norm'] == 1.0 and agent['bound_coef'] == preset['bound_coef']


@pytest.mark.unit
def test_resume_differences_ignore_flags_paths_and_budget(tmp_path):
    a = study.study_params('curla', 0, 1000, tmp_path / 'r')
    b = study.study_params('curla', 0, 2000, tmp_path.resolve() / 'r', resume=True)
    assert study.resume_differences(a, b) == []
    c = study.study_params('curla', 0, 1000, tmp_path / 'r', eval_every=5)
    assert study.resume_differences(a, c) == ['curla_trainer.eval_every: 10 in the run, 5 now']


@pytest.mark.slow
def test_study_run_tiny_budget_produces_the_layout(tmp_path):
    lines = []
    kwargs = dict(runs_dir=tmp_path / 'runs', out=tmp_path / 'tree', final_episodes=2,
                  eval_every=2, max_episode_steps=50, final_max_steps=10, echo=lines.append)
    assert study.run('onefold', 2, 200, **kwargs) == 0
    seed = tmp_path / 'tree' / 'paper' / 'onefold' / 'seed2'
    assert sorted(p.name for p in seed.iterdir()) == sorted(study.FILES)
    run_dir = tmp_path / 'runs' / 'study-paper-onefold-s2'
    assert (run_dir / 'checkpoints' / 'agent.pt').exists()
    runs = study.load_study(tmp_path / 'tree')
    records = runs[0].records
    evals = [r for r in records if r.evaluation]
    assert [r.eval_action for r in evals][:2] == ['mean', 'expected']
    assert evals[0].seed == evals[1].seed and max(r.total_steps for r in records) == 200
    final = json.loads((seed / 'final_eval.json').read_text())
    assert list(final['parts']) == [p.name for p in study.FINAL_PARTS]
    assert final['parts']['lap_traffic']['traffic'] == 20
    assert final['parts']['oval']['track'] == 'oval'
    # two episodes in traffic (seeds 0, 1); the empty blocks once (the seed changes nothing)
    assert [e['seed'] for e in final['parts']['lap_traffic']['episodes']] == [0, 1]
    assert all(len(p['episodes']) == 1 for name, p in final['parts'].items()
               if name != 'lap_traffic')
    assert all(p['episodes'][0]['steps'] <= 10 for p in final['parts'].values())
    assert final['parts']['lap_empty_mean']['episodes'][0]['eval_action'] == 'mean'
    config = json.loads((seed / 'config.json').read_text())
    assert (config['agent'], config['seed'], config['total_steps']) == ('onefold', 2, 200)
    # Again: the run resumes (already finished) and its final evaluation is kept.
    lines.clear()
    assert study.run('onefold', 2, 200, **kwargs) == 0
    assert any('resuming' in line for line in lines)
    assert sum('done before, kept' in line for line in lines) == len(study.FINAL_PARTS)
    table = study.study_table(runs)
    assert table['paper']['onefold']['training_steps'].mean == 200.0


@pytest.mark.unit
def test_without_a_round_in_the_last_tenth_the_last_round_stands_for_the_end(tmp_path):
    # Training episodes of 100 steps up to 600, then one of 400 (to 1000): the last round
    # (after the 6th episode, at 600 steps) is before the 900-step window.
    rows, episode = [], 0
    for i, steps in enumerate((100, 200, 300, 400, 500, 600, 1000)):
        rows.append(record(episode, i, steps, 1, laps=0.1))
        episode += 1
        if i in (2, 5):
            for action, laps in (('mean', 0.2 * i), ('expected', 0.3 * i)):
                rows.append(record(episode, i + 1, steps, 1, action, laps=laps, kmh=10 * i))
                episode += 1
    run = study.SeedRun(arm='paper', agent='curla', seed=0, path=tmp_path, records=rows,
                        config={}, final=None)
    figs = study.seed_figures(run)
    assert figs['eval_laps_mean'] == pytest.approx(1.0)       # round 2 (i = 5), not 0.4
    assert figs['eval_laps_expected'] == pytest.approx(1.5)
    assert figs['eval_kmh_expected'] == 50.0


@pytest.mark.unit
def test_a_figure_that_rounds_to_zero_prints_without_a_sign():
    # laps can be a hair below 0 (a car that rolled back at the start): '-0.000' misleads
    assert study._fmt(-1e-9, '.3f') == '0.000' and study._fmt(-0.0004, '.3f') == '0.000'
    assert study._fmt(-0.0006, '.3f') == '-0.001' and study._fmt(None, '.3f') == '-'
