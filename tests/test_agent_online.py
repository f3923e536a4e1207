import dataclasses
import logging

import numpy as np
import pytest
import torch

from curla_agent.errors import ConfigError
from curla_agent.online import AgentMode, OnlineAgent, OnlineConfig
from curla_agent.ppo import PPOConfig
from curla_sim.ros.join import StampJoin

torch.set_num_threads(1)

TINY = PPOConfig(z_dim=4, n_measurements=3, pi_hidden=(8,), vf_hidden=(8,), horizon=5,
                 batch_size=5, epochs=1)
LAT = np.arange(4, dtype=np.float32) / 4
MEAS = np.array([0.1, 0.5, 29.1666667], np.float32)


def agent(**kw):
    return OnlineAgent(dataclasses.replace(TINY, **kw))


@pytest.mark.unit
def test_step0_reward_ignored_and_reward_k_closes_transition_k_minus_1():
    a = agent()
    assert a.on_step(LAT, MEAS, 123.0, False, 0).action is not None
    assert len(a.learner.buffer) == 0  # step-0 reward belongs to nothing
    a.on_step(LAT, MEAS, 2.5, False, 1)
    buf = a.learner.buffer
    assert len(buf) == 1 and buf.rewards[0] == 2.5 and buf.dones[0] == 0
    # observation = latent + scaled measurements (speed / v_max -> 1.0)
    np.testing.assert_allclose(buf.obs[0], [0, 0.25, 0.5, 0.75, 0.1, 0.5, 1.0], rtol=1e-6)


@pytest.mark.unit
def test_done_produces_no_action_and_marks_terminal():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    assert a.on_step(LAT, MEAS, -10.0, True, 1) == (None, None, None)
    buf = a.learner.buffer
    assert len(buf) == 1 and buf.rewards[0] == -10.0 and buf.dones[0] == 1
    # next episode: a clean start, no warning
    outcome = a.on_step(LAT, MEAS, 0.0, False, 0)
    assert outcome.action is not None and outcome.warning is None


@pytest.mark.unit
def test_truncated_done_bootstraps_with_value_of_final_state():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    final = np.concatenate([LAT, MEAS * a._scale])
    v = a.learner.value(final)
    a.on_step(LAT, MEAS, 1.0, True, 1, truncated=True)
    assert a.learner.buffer.rewards[0] == pytest.approx(1.0 + 0.99 * v, rel=1e-5)


@pytest.mark.unit
def test_horizon_triggers_update_before_acting():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    for k in range(1, 5):
        assert a.on_step(LAT, MEAS, 1.0, False, k).metrics is None
    outcome = a.on_step(LAT, MEAS, 1.0, False, 5)  # 5th transition completes the horizon
    assert outcome.metrics is not None and a.learner.n_updates == 1
    assert len(a.learner.buffer) == 0 and a._pending is not None


@pytest.mark.unit
def test_nan_latent_warns_sends_neutral_and_records_nothing(caplog):
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    a.on_step(LAT, MEAS, 1.0, False, 1)
    bad = LAT.copy()
    bad[2] = np.nan
    with caplog.at_level(logging.WARNING, logger='curla_agent.online'):
        outcome = a.on_step(bad, MEAS, 1.0, False, 2)
    np.testing.assert_array_equal(outcome.action, [0.0, 0.0])
    assert 'NaN' in outcome.warning and 'NaN' in caplog.text
    buf = a.learner.buffer
    # the transition into the NaN step was dropped; the one before is cut with a bootstrap
    assert len(buf) == 1 and buf.dones[0] == 1 and a._pending is None
    # the next good step starts fresh: no transition yet, one pending
    outcome = a.on_step(LAT, MEAS, 1.0, False, 3)
    assert len(buf) == 1 and a._pending is not None and outcome.warning is None


@pytest.mark.unit
def test_missing_reward_drops_transition_but_acts():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    outcome = a.on_step(LAT, MEAS, None, False, 1)
    assert outcome.action is not None and 'reward missing' in outcome.warning
    assert len(a.learner.buffer) == 0
    outcome = a.on_step(LAT, MEAS, float('nan'), False, 2)
    assert 'reward missing' in outcome.warning and len(a.learner.buffer) == 0
    a.on_step(LAT, MEAS, 3.0, False, 3)
    assert len(a.learner.buffer) == 1 and a.learner.buffer.rewards[0] == 3.0


@pytest.mark.unit
def test_skipped_step_warns_and_repeated_step_resends():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    first = a.on_step(LAT, MEAS, 1.0, False, 1)
    again = a.on_step(LAT, MEAS, 1.0, False, 1)
    np.testing.assert_array_equal(first.action, again.action)
    assert 'repeated' in again.warning and len(a.learner.buffer) == 1
    assert 'expected 2' in a.on_step(LAT, MEAS, 1.0, False, 4).warning
    assert len(a.learner.buffer) == 1 and a.learner.buffer.dones[0] == 1


@pytest.mark.unit
def test_wrong_shape_warns_without_crash():
    a = agent()
    outcome = a.on_step(np.zeros(3), MEAS, 0.0, False, 0)
    assert outcome.action is not None and 'expected 4 and 3' in outcome.warning


@pytest.mark.unit
def test_eval_acts_with_mean_and_never_learns():
    a = OnlineAgent(TINY, mode=AgentMode.EVAL)
    actions = [a.on_step(LAT, MEAS, 1.0, False, k).action for k in range(12)]
    for act in actions[1:]:
        np.testing.assert_array_equal(act, actions[0])
    assert len(a.learner.buffer) == 0 and a.learner.n_updates == 0


@pytest.mark.unit
def test_mode_switch_and_names():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    a.on_step(LAT, MEAS, 1.0, False, 1)
    a.set_mode('eval')
    assert a._pending is None and a.learner.buffer.dones[0] == 1
    with pytest.raises(ConfigError, match="AgentMode: unknown value 'explore'; valid: 'train'"):
        a.set_mode('explore')
    with pytest.raises(ConfigError, match='measurement_scale'):
        OnlineAgent(TINY, OnlineConfig(measurement_scale=(1.0,)))


@pytest.mark.unit
def test_save_load_keeps_counters(tmp_path):
    a = agent()
    for k in range(7):
        a.on_step(LAT, MEAS, 1.0, k == 6, k)
    a.save(tmp_path / 'a.pt')
    b = agent(seed=5)
    b.load(tmp_path / 'a.pt')
    assert (b.n_episodes, b.learner.n_updates, b.learner.n_transitions) == (1, 1, 6)
    np.testing.assert_array_equal(b.on_step(LAT, MEAS, 0, False, 0).action,
                                  a.on_step(LAT, MEAS, 0, False, 0).action)


@pytest.mark.unit
def test_join_completes_on_last_part_and_drops_older():
    j = StampJoin(('latent', 'status', 'reward'))
    assert j.put(10, 'latent', 'L10', now=0.0) is None
    assert j.put(20, 'latent', 'L20', now=0.0) is None
    assert j.put(20, 'status', 'S20', now=0.0) is None
    assert j.put(20, 'reward', 'R20', now=0.0) == {'latent': 'L20', 'status': 'S20',
                                                   'reward': 'R20'}
    assert len(j) == 0 and j.n_discarded == 1  # stamp 10 can no longer complete
    assert j.put(20, 'reward', 'again', now=0.0) is None and j.n_discarded == 2
    with pytest.raises(KeyError, match='expected one of'):
        j.put(30, 'image', None, now=0.0)


@pytest.mark.unit
def test_join_any_arrival_order_and_capacity():
    j = StampJoin(('a', 'b'), capacity=2)
    j.put(1, 'b', 1, now=0.0)
    j.put(2, 'b', 2, now=0.0)
    j.put(3, 'b', 3, now=0.0)  # beyond capacity: the newest goes (the loop's is the oldest)
    assert len(j) == 2 and j.n_discarded == 1 and j.last_drop == 'over capacity'
    assert j.put(2, 'a', 'x', now=0.0) == {'a': 'x', 'b': 2}


@pytest.mark.unit
def test_join_expire_hands_back_steps_without_reward():
    j = StampJoin(('latent', 'status', 'reward'), timeout_s=1.0,
                  partial_ok=('latent', 'status'))
    j.put(5, 'latent', 'L', now=0.0)
    j.put(5, 'status', 'S', now=0.2)
    j.put(6, 'latent', 'only', now=0.2)
    assert j.expire(now=0.9) == []
    assert j.expire(now=1.1) == [(5, {'latent': 'L', 'status': 'S'})]
    assert len(j) == 1  # stamp 6 has waited only 0.9 s
    assert j.expire(now=1.3) == [] and len(j) == 0  # stale and unusable: discarded
    assert j.n_discarded == 1
