"""Both evaluation actions in one run, and the share of states in contact (hand-computed)."""

import numpy as np
import pytest

from curla_agent.errors import ConfigError as AgentConfigError
from curla_agent.online import AgentMode, OnlineAgent
from curla_agent.ppo.config import PPOConfig
from curla_trainer.curriculum import EVAL_SEED_OFFSET, Curriculum, CurriculumConfig
from curla_trainer.episode import EpisodeRules, EpisodeTracker, StepStatus
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import read_records
from curla_trainer.trainer import (
    TRAINER_PARAMS,
    TrainerConfig,
    TrainerCore,
    evaluation_schedule,
    progress_line,
    trainer_config,
)

pytestmark = pytest.mark.unit

BOTH = ('mean', 'expected')


def plan_row(plan):
    return (plan.episode, plan.evaluation, plan.eval_action, plan.seed, plan.stage)


def test_a_round_plans_mean_then_expected_on_one_seed_and_counts_once():
    cfg = CurriculumConfig(train_episodes=4, switch_episode=2, eval_every=2,
                           eval_actions=BOTH, base_seed=10)
    cur = Curriculum.from_name('curla', cfg)
    assert cfg.round_episodes == 2
    assert plan_row(cur.next_episode()) == (0, False, '', 10, 1)
    cur.report(0, False, 0.1, steps=5)
    assert plan_row(cur.next_episode()) == (1, False, '', 11, 1)
    cur.report(1, False, 0.1, steps=5)
    # Round 0, after 2 training episodes (now in stage 2): clip(mean), then E[clip(a)].
    assert plan_row(cur.next_episode()) == (2, True, 'mean', 10 + EVAL_SEED_OFFSET, 2)
    cur.report(2, True, 0.4)
    assert cur.eval_due and cur.state.eval_rounds_done == 0       # one pass is no round
    plan = cur.next_episode()
    assert plan_row(plan) == (3, True, 'expected', 10 + EVAL_SEED_OFFSET, 2)
    assert plan.eval_index == 1 and plan.record_fields()['eval_action'] == 'expected'
    cur.report(3, True, 0.6)
    assert not cur.eval_due and cur.state.eval_rounds_done == 1
    assert cur.state.eval_round_laps == [0.6]                      # the last pass: expected
    assert plan_row(cur.next_episode()) == (4, False, '', 12, 2)
    cur.report(4, False, 0.1, steps=5)
    cur.report(5, False, 0.1, steps=5)
    assert cur.training_done and not cur.finished
    assert plan_row(cur.next_episode()) == (6, True, 'mean', 11 + EVAL_SEED_OFFSET, 2)
    cur.report(6, True, 0.0)
    assert plan_row(cur.next_episode()) == (7, True, 'expected', 11 + EVAL_SEED_OFFSET, 2)
    cur.report(7, True, 0.0)
    assert cur.finished and cur.state.evals_done == 4 and cur.state.eval_rounds_done == 2


def test_two_episodes_a_pass_share_the_seeds_and_resume_mid_round():
    cfg = CurriculumConfig(train_episodes=1, eval_every=1, eval_episodes=2,
                           eval_actions=BOTH, base_seed=0)
    cur = Curriculum.from_name('sca', cfg)
    cur.report(0, False, 0.0, steps=1)
    seen = []
    for episode, laps in zip(range(1, 5), (0.1, 0.2, 0.3, 0.5), strict=True):
        plan = cur.next_episode()
        seen.append((plan.eval_action, plan.seed - EVAL_SEED_OFFSET))
        cur.report(episode, True, laps)
        if episode == 2:  # after the clip(mean) pass: a resumed run goes on with the other
            cur = Curriculum.from_json(cur.to_json())
            assert cur.config.eval_actions == BOTH
    assert seen == [('mean', 0), ('mean', 1), ('expected', 0), ('expected', 1)]
    assert cur.finished and cur.state.eval_round_laps == [pytest.approx(0.4)]


def test_one_action_keeps_the_old_seeds_and_old_states_read():
    cfg = CurriculumConfig(train_episodes=2, eval_every=1, eval_episodes=2, base_seed=5)
    assert cfg.eval_actions == ('expected',)
    cur = Curriculum.from_name('curla', cfg)
    seeds = []
    for episode in range(6):
        plan = cur.next_episode()
        seeds.append((plan.evaluation, plan.eval_action, plan.seed))
        cur.report(episode, plan.evaluation, 0.0, steps=1)
    off = 5 + EVAL_SEED_OFFSET
    assert seeds == [(False, '', 5), (True, 'expected', off), (True, 'expected', off + 1),
                     (False, '', 6), (True, 'expected', off + 2), (True, 'expected', off + 3)]
    data = cur.to_dict()
    del data['config']['eval_actions']  # a trainer_state.json from before the field
    assert Curriculum.from_dict(data).config.eval_actions == ('expected',)


@pytest.mark.parametrize('value, message', [
    ((), 'at least one'), (('greedy',), 'unknown'), (('mean', 'mean'), 'twice')])
def test_bad_eval_actions_are_refused(value, message):
    with pytest.raises(ConfigError, match=message):
        CurriculumConfig(eval_actions=value)


def test_parameters_and_the_graph_guard():
    assert TRAINER_PARAMS['eval_actions'] == ('expected',)
    assert trainer_config({}).curriculum.eval_actions == ('expected',)
    # The trainer node (no per-episode switch) refuses two actions; the in-process loop not.
    with pytest.raises(ConfigError, match='cannot switch'):
        trainer_config({'eval_actions': ['mean', 'expected']})
    both = trainer_config({'eval_actions': 'mean, expected'}, switches_eval_action=True)
    assert both.curriculum.eval_actions == BOTH
    assert trainer_config({'eval_actions': ['mean']}).curriculum.eval_actions == ('mean',)
    schedule = evaluation_schedule({'evaluate_episodes': 1, 'eval_actions': ['mean']}, 1000.0)
    assert schedule.next_episode().eval_action == 'mean'


def fake_status(k):
    return {'alpha': 0.0, 'd': 0.0, 'speed_kmh': 36.0, 'collision_intensity': 0.0,
            'laps': 0.0005 * k}


def test_records_carry_the_action_into_metrics_csv(tmp_path):
    cfg = CurriculumConfig(train_episodes=2, eval_every=2, eval_actions=BOTH)
    config = TrainerConfig(agent='onefold', curriculum=cfg, rules=EpisodeRules(max_steps=3),
                           tensorboard=False)
    core = TrainerCore(config, 1000.0, tmp_path)
    lines = []
    while (plan := core.next_plan()) is not None:
        core.begin(plan)
        k = 0
        while not (decision := core.on_step(fake_status(k), k * 50_000_000)).done:
            k += 1
        lines.append(progress_line(decision.record, core.curriculum, k + 1, 1.0))
    core.close()
    rows = [(r.evaluation, r.eval_action, r.seed) for r in read_records(tmp_path / 'metrics.csv')]
    assert rows == [(False, '', 0), (False, '', 1), (True, 'mean', EVAL_SEED_OFFSET),
                    (True, 'expected', EVAL_SEED_OFFSET)]
    assert '[eval mean]' in lines[2] and '[eval ]' in lines[3]


def test_the_agent_switches_its_evaluation_action_at_run_time():
    agent = OnlineAgent(PPOConfig(seed=3), mode=AgentMode.EVAL)
    latent, meas = np.linspace(-1, 1, 64, dtype=np.float32), np.array([0.0, 0.0, 3.0])
    obs = np.concatenate([latent, meas * agent.online.measurement_scale]).astype(np.float32)
    greedy = agent.learner.act(obs, deterministic=True, expected=False).action
    expected = agent.learner.act(obs, deterministic=True, expected=True).action
    assert not np.allclose(greedy, expected)
    agent.set_mode(AgentMode.EVAL, eval_action='mean')
    assert agent.eval_action == 'mean'
    np.testing.assert_allclose(agent.on_step(latent, meas, 0.0, False, 0).action, greedy)
    agent.set_mode(AgentMode.EVAL, eval_action='expected')
    np.testing.assert_allclose(agent.on_step(latent, meas, 0.0, False, 1).action, expected)
    agent.set_mode(AgentMode.EVAL)  # the policy's own: eval_expected_action (True)
    assert agent.eval_action == 'expected'
    np.testing.assert_allclose(agent.on_step(latent, meas, 0.0, False, 2).action, expected)
    assert agent.ppo.eval_expected_action is True  # what a checkpoint holds is untouched
    with pytest.raises(AgentConfigError, match='unknown evaluation action'):
        agent.set_mode(AgentMode.EVAL, eval_action='greedy')


def test_contact_steps_count_every_state_in_contact():
    tracker = EpisodeTracker(EpisodeRules(collision_threshold=1.0))
    intensities = [0.0, 2.0, 3.0, 0.5, 5.0, 1.0, 0.0]
    for k, hit in enumerate(intensities):
        tracker.step(StepStatus(0.05 * k, 36.0, 0.0, 0.001 * k, hit, 0.0))
    tracker.abort()
    record = tracker.record(episode=0, train_episode=0, agent='curla', stage=2, evaluation=False,
                            seed=0, traffic=20, start_s=0.0)
    # Above 1.0: states 1, 2 (one contact) and 4 (another): 2 events, 3 states of 7.
    assert (record.collisions, record.contact_steps, record.steps) == (2, 3, 6)
    tracker.reset()
    assert tracker.contact_steps == 0
