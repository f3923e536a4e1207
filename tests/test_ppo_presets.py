"""`curla train --ppo NAME`: the agent's PPO presets (curla_trainer/config/ppo.yaml)."""

import json

import pytest
import yaml

from curla_agent.ppo.config import PPOConfig
from curla_trainer import launch
from curla_trainer.cli import main
from curla_trainer.errors import ConfigError


def resolved(tmp_path, ppo, **overrides):
    return launch.resolve(launch.load_yaml(launch.DEFAULT_PARAMS), None, overrides,
                          tmp_path / 'run', None, False, ppo)


def agent_of(params):
    return params['curla_agent']['ros__parameters']


@pytest.mark.unit
def test_tuned_sets_only_the_agent_options_it_names(tmp_path):
    default = agent_of(resolved(tmp_path, None))
    assert agent_of(resolved(tmp_path, 'paper')) == default
    tuned = agent_of(resolved(tmp_path, 'tuned'))
    changed = {k: v for k, v in tuned.items() if default.get(k) != v}
    assert changed == {'action_distribution': 'linear', 'weight_init': 'orthogonal',
                       'bound_coef': 0.5, 'max_grad_norm': 0.5, 'eval_ema': 0.99,
                       'obs_stack': 2, 'anchor_coef': 1.0}
    # Every value is a valid PPO option.
    PPOConfig(**{k: tuned[k] for k in changed})
    # The trainer's parameters are the preset's business no more than the run's.
    assert (resolved(tmp_path, 'tuned')['curla_trainer']
            == resolved(tmp_path, None)['curla_trainer'])


@pytest.mark.unit
def test_an_unknown_preset_is_named(tmp_path):
    with pytest.raises(ConfigError, match="unknown PPO preset 'fast'; valid: paper, tuned"):
        resolved(tmp_path, 'fast', total_steps=100)


@pytest.mark.unit
def test_resume_refuses_another_ppo(tmp_path, capsys):
    run = tmp_path / 'r'
    run.mkdir()
    (run / 'trainer_state.json').write_text('{}')
    assert main(['train', '--resume', str(run), '--ppo', 'tuned']) == 1
    assert '--ppo starts a new run' in capsys.readouterr().err


@pytest.mark.slow
def test_a_tuned_run_trains_in_process_and_keeps_its_settings(tmp_path, capsys):
    code = main(['train', '--in-process', '--ppo', 'tuned', '--run', 't', '--runs-dir',
                 str(tmp_path), '--total-steps', '300', '--max-episode-steps', '100',
                 '--seed', '3', '--start-policy', 'lap_start'])
    assert code == 0, capsys.readouterr().out
    run = tmp_path / 't'
    params = yaml.safe_load((run / 'params.yaml').read_text())
    agent = agent_of(params)
    assert agent['max_grad_norm'] == 0.5 and agent['action_distribution'] == 'linear'
    assert params['curla_trainer']['ros__parameters']['start_policy'] == 'lap_start'
    assert json.loads((run / 'config.json').read_text())['ppo'] == 'tuned'
    state = json.loads((run / 'trainer_state.json').read_text())['state']
    assert state['train_steps'] == 300


def test_the_train_command_offers_the_presets_its_files_define(tmp_path, monkeypatch):
    from curla_trainer.cli import build_parser

    ppo = tmp_path / 'ppo.yaml'
    ppo.write_text('paper: {}\nfast:\n  lr: 0.001\n')
    monkeypatch.setattr(launch, 'PPO_PRESETS', ppo)
    parser = build_parser()
    assert parser.parse_args(['train', '--ppo', 'fast']).ppo == 'fast'
    with pytest.raises(SystemExit):
        parser.parse_args(['train', '--ppo', 'tuned'])
    assert parser.parse_args(['train', '--preset', 'quick']).preset == 'quick'


def test_an_in_process_run_anchors_at_the_curriculum_switch(tiny_train, tmp_path):
    # 150 steps, the switch at step 64 (episode 2, from step 120), the first update at 128:
    # the anchor is the policy before any update, the weights any learner of the seed
    # starts with; the run without anchor_coef holds none.
    import dataclasses

    import torch

    from curla_agent.online import agent_configs
    from curla_agent.ppo import PPOLearner
    from curla_agent.ppo.checkpoint import load_checkpoint
    from curla_trainer import launch

    base = launch.load_yaml(launch.DEFAULT_PARAMS)
    launch.node_params(base, 'curla_agent')['anchor_coef'] = 1.0
    params = tiny_train(tmp_path / 'anchored', seed=1, base=base)
    state = load_checkpoint(tmp_path / 'anchored' / 'checkpoints' / 'agent.pt')
    assert state['n_updates'] == 1 and state['anchor_actions'] == 2
    ppo, _ = agent_configs(launch.node_params(params, 'curla_agent'))
    fresh = PPOLearner(dataclasses.replace(ppo, seed=1)).model.state_dict()
    assert all(torch.equal(v, fresh[k]) for k, v in state['anchor_model'].items())
    assert not all(torch.equal(v, fresh[k]) for k, v in state['model'].items())
    tiny_train(tmp_path / 'plain', seed=1)
    assert 'anchor_model' not in load_checkpoint(tmp_path / 'plain' / 'checkpoints' / 'agent.pt')
