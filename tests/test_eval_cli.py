"""`curla eval`: which agent, its seed, policy files, the in-process evaluation, the CLI.

Tests marked `slow` use `tiny_run` (conftest: a 150-step in-process training, a few
seconds) or train one more; the others are pure.
"""

import hashlib
import json
import re

import numpy as np
import pytest
import yaml

from curla_agent.errors import CheckpointError
from curla_trainer import launch
from curla_trainer.cli import main
from curla_trainer.episode import EpisodeRecord, Termination
from curla_trainer.errors import ConfigError
from curla_trainer.evaluate import (
    AgentSource,
    encoder_sha256,
    encoder_warning,
    eval_params,
    evaluate,
    resolve_agent,
    summarize,
)
from curla_trainer.metrics import read_records

slow = pytest.mark.slow
unit = pytest.mark.unit

SUMMARY_KEYS = {'episodes', 'laps_mean', 'avg_speed_kmh_mean', 'collisions_per_km_mean',
                'termination_counts'}


def base_params(trainer_seed=None, agent_seed=None):
    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    if trainer_seed is not None:
        launch.node_params(base, 'curla_trainer')['seed'] = trainer_seed
    if agent_seed is not None:
        launch.node_params(base, 'curla_agent')['seed'] = agent_seed
    return base


def resolved(base, tmp_path, **overrides):
    return launch.resolve(base, None, overrides, run_dir=tmp_path / 'run', bag_dir=None,
                          resume=False)


def seeds(params):
    return (params['curla_trainer']['ros__parameters']['seed'],
            params['curla_agent']['ros__parameters']['seed'])


# -- the agent's seed follows the run's ------------------------------------------------


@unit
def test_shipped_params_leave_the_agent_seed_to_the_trainer():
    assert 'seed' not in launch.node_params(base_params(), 'curla_agent')


@unit
def test_a_seed_override_seeds_the_agent_too(tmp_path):
    assert seeds(resolved(base_params(), tmp_path, seed=5)) == (5, 5)
    # ... even over an agent seed of the params file (the old bug: curla.yaml's seed: 0)
    assert seeds(resolved(base_params(agent_seed=0), tmp_path, seed=5)) == (5, 5)


@unit
def test_without_an_override_the_agent_gets_the_trainers_seed(tmp_path):
    assert seeds(resolved(base_params(trainer_seed=7), tmp_path)) == (7, 7)
    # `curla train` passes every unset option as None: that is no override
    assert seeds(resolved(base_params(trainer_seed=7), tmp_path, seed=None)) == (7, 7)
    # a params file's own agent seed stays when the command line gives none
    assert seeds(resolved(base_params(trainer_seed=7, agent_seed=3), tmp_path)) == (7, 3)


@unit
def test_resolve_refuses_unknown_overrides(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown trainer parameters \['sede'\]"):
        resolved(base_params(), tmp_path, sede=1)


# -- resolve_agent ----------------------------------------------------------------------


def fake_run(path, agent='onefold', checkpoint=True):
    """A run directory as `resolve_agent` checks it (the checkpoint is not read)."""
    path.mkdir(parents=True)
    params = base_params()
    launch.node_params(params, 'curla_trainer')['agent'] = agent
    (path / 'params.yaml').write_text(yaml.safe_dump(params))
    if checkpoint:
        (path / 'checkpoints').mkdir()
        (path / 'checkpoints' / 'agent.pt').write_bytes(b'not read here')
    return path


def path_in(message_path):
    return re.escape(str(message_path))


@unit
def test_resolve_agent_errors_name_the_path(tmp_path, monkeypatch):
    missing = tmp_path / 'missing.pt'
    with pytest.raises(ConfigError, match=f'no policy file at {path_in(missing)}$'):
        resolve_agent('pretrained', checkpoint=str(missing))
    import curla_agent.online

    shipped = tmp_path / 'weights' / 'pretrained_policy.pt'
    monkeypatch.setattr(curla_agent.online, 'PRETRAINED_POLICY', shipped)
    with pytest.raises(ConfigError, match=f'{path_in(shipped)}: this install ships none'):
        resolve_agent('pretrained')
    nowhere = tmp_path / 'nonexistent_dir'
    with pytest.raises(ConfigError, match=f'--agent {path_in(nowhere)}: not .pretrained.'):
        resolve_agent(str(nowhere))
    bare = tmp_path / 'bare'
    bare.mkdir()
    with pytest.raises(ConfigError, match=f'{path_in(bare / "params.yaml")} is missing'):
        resolve_agent(str(bare))
    run = fake_run(tmp_path / 'fresh', checkpoint=False)
    with pytest.raises(ConfigError,
                       match=f'no checkpoint at {path_in(run / "checkpoints" / "agent.pt")}'):
        resolve_agent(str(run))
    other = tmp_path / 'other.pt'
    with pytest.raises(ConfigError, match=f'no checkpoint at {path_in(other)}$'):
        resolve_agent(str(run), checkpoint=str(other))


@unit
def test_resolve_agent_of_a_run_dir(tmp_path):
    run = fake_run(tmp_path / 'run', agent='onefold')
    source = resolve_agent(str(run))
    assert source == AgentSource(str(run), run / 'checkpoints' / 'agent.pt',
                                 yaml.safe_load((run / 'params.yaml').read_text()), 'onefold')
    other = tmp_path / 'x.pt'
    other.write_bytes(b'')
    assert resolve_agent(str(run), checkpoint=str(other)).policy_file == other


@unit
def test_eval_params_set_the_evaluation_up(tmp_path):
    run = fake_run(tmp_path / 'run', agent='sca')
    source = resolve_agent(str(run))
    params = eval_params(source, 4, traffic=6, action='mean', seed=9, laps=1.5,
                         max_episode_steps=70)
    trainer = params['curla_trainer']['ros__parameters']
    assert {k: trainer[k] for k in ('agent', 'track', 'traffic', 'laps', 'max_episode_steps',
                                    'evaluate_episodes', 'seed', 'resume')} == {
        'agent': 'sca', 'track': 'highway', 'traffic': 6, 'laps': 1.5,
        'max_episode_steps': 70, 'evaluate_episodes': 4, 'seed': 9, 'resume': False}
    agent = params['curla_agent']['ros__parameters']
    assert agent['mode'] == 'eval' and agent['eval_expected_action'] is False
    assert agent['policy_file'] == str((run / 'checkpoints' / 'agent.pt').resolve())
    assert (agent['load_on_start'], agent['checkpoint_dir']) == (False, '')
    track = eval_params(source, 1, track='oval')
    assert track['curla_sim']['ros__parameters']['track'] == 'oval'
    assert track['curla_trainer']['ros__parameters']['track'] == 'oval'
    assert source.params['curla_trainer']['ros__parameters']['agent'] == 'sca'  # a copy
    with pytest.raises(ConfigError, match="--action 'median': valid: expected, mean"):
        eval_params(source, 1, action='median')


# -- the command line's errors ----------------------------------------------------------


@unit
@pytest.mark.parametrize('command', ['eval', 'drive'])
def test_a_missing_run_dir_is_a_usage_error(command, tmp_path, capsys):
    missing = tmp_path / 'runs' / 'nope'
    assert main([command, '--agent', str(missing)]) == 2
    out, err = capsys.readouterr()
    assert out == ''
    assert err == f"curla {command}: error: --agent {missing}: not 'pretrained' and not a " \
                  'run directory\n'


@unit
def test_drive_refusals_are_usage_errors(tmp_path, capsys):
    run = fake_run(tmp_path / 'run')
    out = tmp_path / 'out'
    assert main(['drive', '--agent', str(run), '--gif', str(tmp_path / 'd.gif'), '--no-bag',
                 '--out', str(out)]) == 2
    assert capsys.readouterr().err == 'curla drive: error: --gif needs the bag; drop --no-bag\n'
    assert not out.exists()  # refused before anything started
    out.mkdir()
    (out / 'metrics.csv').write_text('')
    assert main(['drive', '--agent', str(run), '--no-bag', '--out', str(out)]) == 2
    assert capsys.readouterr().err == f'curla drive: error: {out} already holds a run\n'


@slow
def test_a_bad_track_file_fails_naming_the_file(tiny_run, tmp_path, capsys):
    bad = tmp_path / 'half.yaml'
    bad.write_text(yaml.safe_dump({'name': 'half', 'free': [0, 2], 'pieces': [
        {'straight': 0}, {'arc': {'radius': 100, 'angle': 90}}, {'straight': 0},
        {'arc': {'radius': 100, 'angle': 90}}]}))
    # A bad --track is a usage error, as a bad --agent: checked before anything runs, exit 2.
    assert main(['eval', '--agent', str(tiny_run), '--episodes', '1', '--track', str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'curla eval: error: {bad}: the arcs turn 180 degrees in total')
    assert err.count('\n') == 1


# -- summarize --------------------------------------------------------------------------


def record(**kw):
    base = dict(episode=0, train_episode=0, agent='curla', stage=2, evaluation=True, laps=1.0,
                distance_m=1000.0, time_s=100.0, avg_speed_kmh=30.0, collisions=0,
                collisions_per_km=0.0, episode_return=10.0, steps=100,
                termination=Termination.LAPS_DONE, seed=0, traffic=0, start_s=0.0)
    return EpisodeRecord(**{**base, **kw})


@unit
def test_summarize_hand_computed():
    records = [record(), record(episode=1, seed=1, laps=0.25, avg_speed_kmh=50.0, collisions=3,
                                collisions_per_km=12.0, episode_return=-4.0, steps=30,
                                termination='off_lane')]
    summary = summarize(records, agent='runs/x', track='oval')
    assert summary == {
        'agent': 'runs/x', 'track': 'oval', 'n_episodes': 2, 'laps_mean': 0.625,
        'laps_min': 0.25, 'avg_speed_kmh_mean': 40.0, 'collisions_per_km_mean': 6.0,
        'episode_return_mean': 3.0, 'steps_total': 130,
        'termination_counts': {'laps_done': 1, 'off_lane': 1},
        'episodes': [r.as_row() for r in records]}
    json.dumps(summary)  # JSON-able as written
    with pytest.raises(ConfigError, match='no episodes'):
        summarize([])


# -- policy files -----------------------------------------------------------------------


def random_obs(n, dim, seed=0):
    rng = np.random.default_rng(seed)
    return rng.standard_normal((n, dim)).astype(np.float32)


def actions(agent, obs):
    return np.stack([agent.learner.act(o, deterministic=True).action for o in obs])


@unit
def test_from_file_acts_exactly_as_the_live_learner(tmp_path):
    import torch

    from curla_agent.online import OnlineAgent
    from curla_agent.ppo import PPOConfig

    torch.set_num_threads(1)
    live = OnlineAgent(PPOConfig(seed=3, horizon=16, batch_size=8, epochs=1))
    obs = random_obs(17, live.ppo.obs_dim, seed=1)
    for t in range(16):  # one update, so the weights are not the initial ones
        act = live.learner.act(obs[t])
        live.learner.add(obs[t], act.raw_action, act.log_prob, act.value, 1.0, done=False)
    live.learner.update(obs[16])
    assert live.learner.n_updates == 1
    path = live.save(tmp_path / 'agent.pt')
    loaded = OnlineAgent.from_file(path)
    probe = random_obs(8, live.ppo.obs_dim, seed=2)
    np.testing.assert_array_equal(actions(loaded, probe), actions(live, probe))
    assert loaded.policy_info['n_updates'] == 1


@slow
def test_export_policy_round_trip(tiny_run, tmp_path):
    import torch

    from curla_agent.online import POLICY_FORMAT, OnlineAgent, agent_configs, export_policy
    from curla_agent.ppo.checkpoint import load_checkpoint

    checkpoint = tiny_run / 'checkpoints' / 'agent.pt'
    policy = export_policy(checkpoint, tmp_path / 'policy.pt', info={'note': 'test'})
    state = load_checkpoint(policy)
    assert state['format'] == POLICY_FORMAT
    assert set(state) == {'format', 'config', 'online', 'model', 'info'}  # no optimizer
    assert {v.dtype for v in state['model'].values()} == {torch.float16}
    full = load_checkpoint(checkpoint)
    assert {v.dtype for v in full['model'].values()} == {torch.float32}
    assert state['model'].keys() == full['model'].keys()
    for name, value in state['model'].items():
        assert torch.equal(value, full['model'][name].half()), name
    # fp16 weights, no Adam moments: well under a quarter of the checkpoint
    assert policy.stat().st_size < checkpoint.stat().st_size / 4
    assert state['info']['note'] == 'test' and state['info']['n_updates'] == 1

    # The fp32 checkpoint read as a policy acts exactly as the learner the run resumes.
    agent_p = yaml.safe_load((tiny_run / 'params.yaml').read_text())['curla_agent'][
        'ros__parameters']
    learner = OnlineAgent(*agent_configs(agent_p))
    learner.load(checkpoint)
    fp32 = OnlineAgent.from_file(checkpoint)
    obs = random_obs(6, fp32.ppo.obs_dim, seed=4)
    np.testing.assert_array_equal(actions(fp32, obs), actions(learner, obs))
    fp16 = OnlineAgent.from_file(policy)
    assert fp16.policy_info['note'] == 'test'
    np.testing.assert_allclose(actions(fp16, obs), actions(fp32, obs), atol=1e-2, rtol=0)
    mean16 = OnlineAgent.from_file(policy, eval_expected_action=False)
    mean32 = OnlineAgent.from_file(checkpoint, eval_expected_action=False)
    np.testing.assert_allclose(actions(mean16, obs), actions(mean32, obs), atol=1e-2, rtol=0)

    # A truncated file is a CheckpointError that names it.
    data = policy.read_bytes()
    broken = tmp_path / 'broken.pt'
    broken.write_bytes(data[:len(data) // 2])
    with pytest.raises(CheckpointError, match=f'cannot read checkpoint {path_in(broken)}'):
        OnlineAgent.from_file(broken)
    foreign = tmp_path / 'foreign.pt'
    torch.save({'format': 'someone/else', 'model': {}}, foreign)
    with pytest.raises(CheckpointError, match=f'{path_in(foreign)}: not a curla agent'):
        OnlineAgent.from_file(foreign)


@slow
def test_agent_export_command_records_the_provenance(tiny_run, tmp_path, capsys):
    from curla_agent.online import OnlineAgent, read_policy
    from curla_agent.vae.weights_io import shipped_path

    out = tmp_path / 'pretrained_policy.pt'
    assert main(['agent', 'export', str(tiny_run), '--out', str(out), '--note', 'n1']) == 0
    assert capsys.readouterr().out.startswith(f'{out}: ')
    sha = hashlib.sha256(shipped_path('segmentation').read_bytes()).hexdigest()
    info = read_policy(out)['info']
    assert {k: info[k] for k in ('run', 'agent', 'track', 'seed', 'encoder_target',
                                 'encoder_sha256', 'note')} == {
        'run': 'run', 'agent': 'curla', 'track': 'highway', 'seed': 1,
        'encoder_target': 'segmentation', 'encoder_sha256': sha, 'note': 'n1'}
    source = resolve_agent('pretrained', checkpoint=str(out))
    assert (source.label, source.policy_file, source.agent) == ('pretrained', out, 'curla')
    params = eval_params(source, 1)
    assert encoder_sha256(params) == sha
    agent = OnlineAgent.from_file(out)
    assert encoder_warning(source, params, agent) is None
    agent.policy_info['encoder_sha256'] = '0' * 64
    assert 'trained on other encoder weights' in encoder_warning(source, params, agent)


# -- the in-process evaluation ----------------------------------------------------------


@pytest.fixture(scope='module')
def two_episodes(tiny_run):
    return evaluate(resolve_agent(str(tiny_run)), 2, max_episode_steps=40, echo=None)


FIELDS = ('laps', 'time_s', 'collisions', 'episode_return', 'steps', 'termination')


@slow
def test_evaluation_is_deterministic_on_the_empty_road(two_episodes):
    first, second = two_episodes
    assert [(r.episode, r.evaluation, r.seed, r.traffic, r.start_s, r.stage, r.total_steps)
            for r in two_episodes] == [(0, True, 0, 0, 0.0, 2, 0), (1, True, 1, 0, 0.0, 2, 0)]
    assert (first.steps, first.termination) == (40, Termination.STEP_CAP)
    assert {f: getattr(first, f) for f in FIELDS} == {f: getattr(second, f) for f in FIELDS}
    # The sim clock runs on over resets (episode 1 starts at 2.05 s), so the odometer's dt
    # are other floats: equal speeds, a distance equal but for the last bits.
    assert second.distance_m == pytest.approx(first.distance_m, rel=1e-12, abs=0)
    assert second.avg_speed_kmh == pytest.approx(first.avg_speed_kmh, rel=1e-12, abs=0)
    assert first.laps > 0.0 and first.episode_return != 0.0
    summary = summarize(two_episodes)
    assert SUMMARY_KEYS <= set(summary)
    assert summary['laps_mean'] == (first.laps + second.laps) / 2 == first.laps
    assert summary['avg_speed_kmh_mean'] == (first.avg_speed_kmh + second.avg_speed_kmh) / 2
    assert summary['episode_return_mean'] == (first.episode_return
                                              + second.episode_return) / 2
    assert (summary['steps_total'], summary['termination_counts']) == (80, {'step_cap': 2})


@slow
def test_mean_and_expected_actions_drive_differently(tiny_run, two_episodes):
    mean, = evaluate(resolve_agent(str(tiny_run)), 1, action='mean', max_episode_steps=40,
                     echo=None)
    expected = two_episodes[0]
    assert mean.steps == expected.steps == 40
    # clip(mean) vs E[clip(a)]: other throttle, so another distance and return
    assert mean.episode_return != expected.episode_return
    assert mean.distance_m != expected.distance_m


@slow
def test_eval_json_prints_one_object_on_stdout(tiny_run, tmp_path, capfd):
    out_file = tmp_path / 'summary.json'
    assert main(['eval', '--agent', str(tiny_run), '--episodes', '1', '--max-episode-steps',
                 '20', '--json', '--out', str(out_file)]) == 0
    out, err = capfd.readouterr()
    assert out.endswith('}\n') and out.count('\n') == 1
    summary = json.loads(out)
    assert SUMMARY_KEYS <= set(summary)
    assert summary == json.loads(out_file.read_text())
    assert (summary['n_episodes'], summary['termination_counts']) == (1, {'step_cap': 1})
    assert (summary['agent'], summary['curriculum_agent'], summary['action']) == (
        str(tiny_run), 'curla', 'expected')
    assert len(summary['episodes']) == 1 and summary['episodes'][0]['steps'] == 20
    assert 'episode     0 [eval ] eval 1/1 stage 2 ' in err  # progress on stderr


# -- the run's seed seeds the agent (in-process training) -------------------------------


def rows_without_wall_time(run):
    return [{**r.as_row(), 'wall_time_s': None} for r in read_records(run / 'metrics.csv')]


def stage1(rows):
    return [{k: v for k, v in r.items() if k != 'seed'} for r in rows if r['stage'] == 1]


@slow
def test_the_same_seed_gives_the_same_metrics(tiny_run, tiny_train, tmp_path):
    tiny_train(tmp_path / 'again', seed=1)
    again, first = rows_without_wall_time(tmp_path / 'again'), rows_without_wall_time(tiny_run)
    # 60 + 60 steps, then the budget cuts the third at 30; one PPO update (horizon 128)
    assert [(r['steps'], r['termination'], r['total_steps']) for r in first] == [
        (60, 'step_cap', 60), (60, 'step_cap', 120), (30, 'budget', 150)]
    assert again == first


@slow
def test_another_seed_gives_other_metrics(tiny_run, tiny_train, tmp_path):
    params = tiny_train(tmp_path / 's2', seed=2)
    assert seeds(params) == (2, 2)
    other, first = rows_without_wall_time(tmp_path / 's2'), rows_without_wall_time(tiny_run)
    assert len(stage1(other)) == len(stage1(first)) == 2
    for a, b in zip(stage1(other), stage1(first), strict=True):
        assert a['laps'] != b['laps'] and a['episode_return'] != b['episode_return']


@slow
def test_the_episode_seed_alone_does_not_change_an_empty_road(tiny_run, tiny_train, tmp_path):
    # What makes the test above a test of the agent's seed: with the agent's seed pinned to
    # 1 in the params file, trainer seed 2 gives stage 1 (no traffic) exactly as seed 1.
    params = tiny_train(tmp_path / 'pinned', seed=None,
                        base=base_params(trainer_seed=2, agent_seed=1))
    assert seeds(params) == (2, 1)
    pinned, first = rows_without_wall_time(tmp_path / 'pinned'), rows_without_wall_time(tiny_run)
    assert [r['seed'] for r in pinned] == [2, 3, 4]
    assert stage1(pinned) == stage1(first)


@unit
def test_a_pretrained_policy_that_brakes_is_driven_with_the_sims_brake(tmp_path):
    import dataclasses

    from curla_agent.online import OnlineAgent
    from curla_agent.ppo import PPOConfig

    tiny = PPOConfig(z_dim=4, pi_hidden=(8,), vf_hidden=(8,), horizon=5, batch_size=5,
                     epochs=1, action_distribution='linear')
    boxes = {'plain': {}, 'pedal': {'action_low': (-1.0, -0.25)},
             'brake3': {'action_low': (-1.0, 0.0, -0.5), 'action_high': (1.0, 1.0, 1.0)}}
    brake = {}
    for name, box in boxes.items():
        OnlineAgent(dataclasses.replace(tiny, **box)).save(tmp_path / f'{name}.pt')
        source = resolve_agent('pretrained', str(tmp_path / f'{name}.pt'))
        brake[name] = launch.node_params(source.params, 'curla_sim').get('use_brake', False)
    assert brake == {'plain': False, 'pedal': True, 'brake3': True}
