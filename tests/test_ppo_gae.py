import numpy as np
import pytest
import torch

from curla_agent.errors import CurlaAgentError
from curla_agent.ppo import PPOConfig, PPOLearner, compute_gae

torch.set_num_threads(1)


@pytest.mark.unit
def test_no_values_discounted_sum():
    # deltas are all 1; A_t = 1 + 0.5 * A_{t+1}
    adv, ret = compute_gae([1, 1, 1], [0, 0, 0], [0, 0, 0], 0.0, gamma=0.5, lam=1.0)
    np.testing.assert_allclose(adv, [1.75, 1.5, 1.0])
    np.testing.assert_allclose(ret, [1.75, 1.5, 1.0])


@pytest.mark.unit
def test_bootstrap_with_last_value():
    # delta1 = 2 + 0.9*2 - 1 = 2.8; delta0 = 1 + 0.9*1 - 0.5 = 1.4; A0 = 1.4 + 0.72*2.8
    adv, ret = compute_gae([1, 2], [0.5, 1.0], [0, 0], 2.0, gamma=0.9, lam=0.8)
    np.testing.assert_allclose(adv, [3.416, 2.8])
    np.testing.assert_allclose(ret, [3.916, 3.8])


@pytest.mark.unit
def test_episode_boundary_cuts_bootstrap_and_chain():
    # done after step 1: t1 gets r - V = 0, t0 does not see t2's large advantage
    adv, ret = compute_gae([1, 1, 1], [1, 1, 1], [0, 1, 0], 10.0, gamma=0.9, lam=0.5)
    np.testing.assert_allclose(adv, [0.9, 0.0, 9.0])
    np.testing.assert_allclose(ret, [1.9, 1.0, 10.0])


@pytest.mark.unit
def test_gamma_zero_is_reward_minus_value():
    adv, _ = compute_gae([3, -1], [1, 2], [0, 0], 5.0, gamma=0.0, lam=0.95)
    np.testing.assert_allclose(adv, [2.0, -3.0])


@pytest.mark.unit
def test_lambda_zero_is_one_step_td():
    # A_t = r_t + 0.5 V(s_{t+1}) - V(s_t): [1 + 0.5*4 - 2, 0 + 0.5*6 - 4]
    adv, _ = compute_gae([1, 0], [2, 4], [0, 0], 6.0, gamma=0.5, lam=0.0)
    np.testing.assert_allclose(adv, [1.0, -1.0])


@pytest.mark.unit
def test_lambda_one_gamma_one_is_monte_carlo_and_terminal_ignores_last_value():
    adv, ret = compute_gae([1, 2, 3], [0, 1, 2], [0, 0, 1], 100.0, gamma=1.0, lam=1.0)
    np.testing.assert_allclose(adv, [6.0, 4.0, 1.0])
    np.testing.assert_allclose(ret, [6.0, 5.0, 3.0])


@pytest.mark.unit
def test_two_episodes_in_one_rollout():
    # gamma 0.5, lam 0.5 (gl = 0.25). Episode A = steps 0-1 (done at 1), B = step 2 (open).
    # t2: 2 + 0.5*4 - 1 = 3; t1: 1 - 2 = -1; t0: (0 + 0.5*2 - 1) + 0.25*(-1) = -0.25
    adv, _ = compute_gae([0, 1, 2], [1, 2, 1], [0, 1, 0], 4.0, gamma=0.5, lam=0.5)
    np.testing.assert_allclose(adv, [-0.25, -1.0, 3.0])


@pytest.mark.unit
def test_shape_mismatch_raises():
    with pytest.raises(ValueError, match='one length'):
        compute_gae([1, 2], [1], [0, 0], 0.0, 0.9, 0.9)


# --- GAE through the learner (the SB3 tests/test_gae.py way) --------------------------
# A PPOLearner with a value function forced to V(s) = s_0 is pushed a known rollout; the
# advantages and returns its update() hands to ppo_update are captured and compared with
# numbers worked out by hand. gamma 0.5, lambda 0.5 (gamma * lambda = 0.25) and dyadic
# inputs keep every figure exact in float32.
#
# Transitions t0..t3: V(s_t) = [2, 4, 2, 0], rewards [1, 2, 3, 1]; an episode ends after
# t1 (its next state has V = 8); the rollout stops after t3 in mid-episode, at a state
# with V = 6, which update() bootstraps: delta_3 = 1 + 0.5 * 6 - 0 = 4.
#   t3: A = 4;                 t2: delta = 3 + 0.5 * 0 - 2 = 1, A = 1 + 0.25 * 4 = 2
# Terminal end after t1 (done, no bootstrap, the chain is cut):
#   t1: delta = 2 - 4 = -2;    t0: delta = 1 + 0.5 * 4 - 2 = 1, A = 1 + 0.25 * -2 = 0.5
# Truncated end after t1 (the reward becomes 2 + 0.5 * V(s') = 2 + 0.5 * 8 = 6, done):
#   t1: delta = 6 - 4 = 2;     t0: A = 1 + 0.25 * 2 = 1.5
# Returns R = A + V.
VALUES = [2.0, 4.0, 2.0, 0.0]
REWARDS = [1.0, 2.0, 3.0, 1.0]
TERMINAL_ADV = [0.5, -2.0, 2.0, 4.0]
TERMINAL_RET = [2.5, 2.0, 4.0, 4.0]
TRUNCATED_ADV = [1.5, 2.0, 2.0, 4.0]
TRUNCATED_RET = [3.5, 6.0, 4.0, 4.0]

GAE_CFG = PPOConfig(z_dim=4, n_measurements=3, pi_hidden=(8,), vf_hidden=(8,), horizon=4,
                    batch_size=4, epochs=1, gamma=0.5, gae_lambda=0.5)


def _obs(v):
    """An observation whose value under `_value_is_first_input` is v (v >= 0)."""
    return np.array([v, 0.0, 0.0, 0.0, 0.1, 0.5, 0.3], np.float32)


def _value_is_first_input(model):
    """Force V(s) = relu(s_0): one hidden unit passes s_0 through, the head reads only it."""
    with torch.no_grad():
        body, head = model.vf_body[0], model.value_head
        for p in (body.weight, body.bias, head.weight, head.bias):
            p.zero_()
        body.weight[0, 0] = 1.0
        head.weight[0, 0] = 1.0


@pytest.fixture
def rollouts(monkeypatch):
    """Every Rollout PPOLearner.update passes to ppo_update (which still runs)."""
    from curla_agent.ppo import learner as learner_module

    seen = []
    real = learner_module.ppo_update

    def capture(model, optimizer, rollout, config, generator, *anchor):
        seen.append(rollout)
        return real(model, optimizer, rollout, config, generator, *anchor)

    monkeypatch.setattr(learner_module, 'ppo_update', capture)
    return seen


def _push(learner, t, done=False, stream=0):
    act = learner.act(_obs(VALUES[t]))
    assert act.value == VALUES[t]  # the forced value function is what act() stores
    learner.add(_obs(VALUES[t]), act.raw_action, act.log_prob, act.value, REWARDS[t], done,
                stream=stream)
    return act


def _check(rollout, advantages, returns):
    np.testing.assert_array_equal(rollout.obs[:, 0].numpy(), VALUES)  # pushed order
    np.testing.assert_array_equal(rollout.advantages.numpy(), advantages)
    np.testing.assert_array_equal(rollout.returns.numpy(), returns)


@pytest.mark.unit
def test_learner_update_uses_gae_with_the_episode_end_and_the_bootstrap(rollouts):
    learner = PPOLearner(GAE_CFG)
    _value_is_first_input(learner.model)
    for t in range(4):
        _push(learner, t, done=t == 1)
    assert learner.ready()
    metrics = learner.update(_obs(6.0))  # mid-episode: bootstrapped with V = 6
    [rollout] = rollouts
    _check(rollout, TERMINAL_ADV, TERMINAL_RET)
    # R - V = A = [0.5, -2, 2, 4] (var 4.796875), R = [2.5, 2, 4, 4] (var 0.796875):
    # 1 - 4.796875 / 0.796875 = 1 - 307 / 51
    assert metrics['explained_variance'] == pytest.approx(-256 / 51, rel=1e-12)
    assert metrics['mean_reward'] == 1.75 and metrics['rollout_len'] == 4.0


@pytest.mark.unit
def test_learner_cut_is_a_truncation_bootstrapped_with_the_given_value(rollouts):
    learner = PPOLearner(GAE_CFG)
    _value_is_first_input(learner.model)
    assert learner.cut(8.0) is False  # nothing stored: nothing to cut
    _push(learner, 0)
    _push(learner, 1)
    assert learner.cut(8.0) is True
    assert learner.buffer.rewards[1] == 6.0 and learner.buffer.dones[1] == 1.0
    assert learner.cut(8.0) is False  # already ended: not bootstrapped twice
    assert learner.buffer.rewards[1] == 6.0
    _push(learner, 2)
    _push(learner, 3)
    metrics = learner.update(_obs(6.0))
    [rollout] = rollouts
    _check(rollout, TRUNCATED_ADV, TRUNCATED_RET)
    # A = [1.5, 2, 2, 4] and R = [3.5, 6, 4, 4] have the same variance, 0.921875
    assert metrics['explained_variance'] == 0.0


def _online_agent():
    """An OnlineAgent on GAE_CFG with V(s) = latent_0; step(v, reward, done, k, truncated)."""
    from curla_agent.online import OnlineAgent

    agent = OnlineAgent(GAE_CFG)
    _value_is_first_input(agent.learner.model)
    measurements = np.array([0.1, 0.5, 0.3], np.float32) / agent._scale  # obs: 0.1, 0.5, 0.3

    def step(v, reward, done, k, truncated=False):
        latent = np.array([v, 0.0, 0.0, 0.0], np.float32)
        return agent.on_step(latent, measurements, reward, done, k, truncated=truncated)

    return agent, step


def _second_episode(agent, step, rollouts):
    """Values 2, 0, then 6 with the horizon full: update(obs), bootstrapped with V = 6."""
    step(2.0, 0.0, False, 0)
    step(0.0, 3.0, False, 1)
    assert rollouts == []
    outcome = step(6.0, 1.0, False, 2)
    assert outcome.action is not None and outcome.metrics is not None
    assert agent.learner.n_updates == 1
    [rollout] = rollouts
    np.testing.assert_allclose(rollout.obs[:, 4:].numpy(), [[0.1, 0.5, 0.3]] * 4, rtol=1e-6)
    return rollout


@pytest.mark.unit
@pytest.mark.parametrize('truncated, advantages, returns', [
    (False, TERMINAL_ADV, TERMINAL_RET), (True, TRUNCATED_ADV, TRUNCATED_RET)],
    ids=['terminal', 'truncated'])
def test_online_agent_episode_end_and_horizon_reach_the_update(rollouts, truncated,
                                                               advantages, returns):
    agent, step = _online_agent()
    # episode 1: states of value 2, 4 and (the step that ends it) 8
    step(2.0, 0.0, False, 0)
    step(4.0, 1.0, False, 1)
    assert step(8.0, 2.0, True, 2, truncated=truncated).action is None
    _check(_second_episode(agent, step, rollouts), advantages, returns)


@pytest.mark.unit
def test_online_agent_dropped_step_cuts_the_chain_with_the_pending_value(rollouts):
    agent, step = _online_agent()
    # episode 1: values 2, 4, 8, then step 3 comes without a usable reward: the transition
    # from the state of value 8 is dropped and the chain cut after t1 with V = 8, as the
    # truncation above (2 + 0.5 * 8 = 6). The episode then restarts without a done: that
    # drop finds the chain already cut and adds nothing.
    step(2.0, 0.0, False, 0)
    step(4.0, 1.0, False, 1)
    step(8.0, 2.0, False, 2)
    assert 'reward missing' in step(1.0, float('nan'), False, 3).warning
    assert list(agent.learner.buffer.rewards[:2]) == [1.0, 6.0]
    assert list(agent.learner.buffer.dones[:2]) == [0.0, 1.0]
    rollout = _second_episode(agent, step, rollouts)
    assert agent.n_dropped == 2
    _check(rollout, TRUNCATED_ADV, TRUNCATED_RET)


@pytest.mark.unit
def test_two_streams_get_gae_each_and_one_update_over_both(rollouts):
    # Stream 0 is the terminal rollout above, stream 1 the same transitions with the
    # truncated end after t1; each is bootstrapped by its own last state (V = 6 and V = 2),
    # and neither chain runs into the other.
    learner = PPOLearner(GAE_CFG, streams=2)
    _value_is_first_input(learner.model)
    for t in range(4):
        _push(learner, t, done=t == 1, stream=0)
        assert not learner.ready()
        if t == 1:
            _push(learner, 0, stream=1)
            _push(learner, 1, stream=1)
            assert learner.cut(8.0, stream=1) is True
        if t == 3:
            _push(learner, 2, stream=1)
            _push(learner, 3, stream=1)
    assert learner.stream_full(0) and learner.stream_full(1) and learner.ready()
    with pytest.raises(CurlaAgentError, match='one last_obs per stream'):
        learner.update([_obs(6.0)])
    metrics = learner.update([_obs(6.0), _obs(2.0)])
    [rollout] = rollouts
    # stream 1 bootstraps t3 with V = 2: delta_3 = 1 + 0.5 * 2 - 0 = 2, t2: 1 + 0.25 * 2
    np.testing.assert_array_equal(rollout.obs[:, 0].numpy(), VALUES + VALUES)
    np.testing.assert_array_equal(rollout.advantages.numpy(),
                                  TERMINAL_ADV + [1.5, 2.0, 1.5, 2.0])
    np.testing.assert_array_equal(rollout.returns.numpy(),
                                  TERMINAL_RET + [3.5, 6.0, 3.5, 2.0])
    assert metrics['rollout_len'] == 8.0
    assert metrics['mean_reward'] == (7.0 + 11.0) / 8  # stream 1's t1 reward is 6 after cut
    assert len(learner.buffers[0]) == len(learner.buffers[1]) == 0


@pytest.mark.unit
def test_the_update_sees_every_stream_transition_as_pushed(rollouts):
    # stream after stream, each in push order: the samples and log-probs the ratio needs
    learner = PPOLearner(GAE_CFG, streams=2)
    _value_is_first_input(learner.model)
    acts = {k: [_push(learner, t, done=t == 3, stream=k) for t in range(4)] for k in (1, 0)}
    learner.update()  # both streams ended with a done: nothing to bootstrap
    [rollout] = rollouts
    pushed = acts[0] + acts[1]
    np.testing.assert_array_equal(rollout.actions.numpy(), [a.raw_action for a in pushed])
    np.testing.assert_array_equal(rollout.log_probs.numpy(),
                                  np.float32([a.log_prob for a in pushed]))
    with pytest.raises(CurlaAgentError, match='streams must be >= 1'):
        PPOLearner(GAE_CFG, streams=0)
