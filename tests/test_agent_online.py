import dataclasses
import logging

import numpy as np
import pytest
import torch

from curla_agent.errors import CheckpointError, ConfigError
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
    assert a.on_step(LAT, MEAS, -10.0, True, 1) == (None, None, None, ())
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
    assert len(a.learner.buffer) == 0 and a.workers[0].pending is not None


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
    assert len(buf) == 1 and buf.dones[0] == 1 and a.workers[0].pending is None
    # the next good step starts fresh: no transition yet, one pending
    outcome = a.on_step(LAT, MEAS, 1.0, False, 3)
    assert len(buf) == 1 and a.workers[0].pending is not None and outcome.warning is None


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
def test_a_stacked_observation_is_the_episodes_last_ones_newest_first(tmp_path):
    a = agent(obs_stack=3)
    assert a.ppo.obs_dim == 3 * 7 and a.learner.buffer.obs.shape[1] == 21
    frames = [LAT + k for k in range(5)]
    one = [np.concatenate([f, MEAS * a._scale]) for f in frames]
    for k in range(3):
        a.on_step(frames[k], MEAS, 1.0, False, k)
    a.on_step(frames[3], MEAS, 1.0, False, 3)   # a repeat of step 3 adds no frame
    a.on_step(frames[4], MEAS, 1.0, False, 3)
    bad = LAT.copy()
    bad[0] = np.nan
    a.on_step(bad, MEAS, 1.0, False, 4)         # rejected: stacks nothing
    buf = a.learner.buffer
    np.testing.assert_allclose(buf.obs[0], np.concatenate([one[0]] * 3), rtol=1e-6)
    np.testing.assert_allclose(buf.obs[1], np.concatenate([one[1], one[0], one[0]]), rtol=1e-6)
    np.testing.assert_allclose(buf.obs[2], np.concatenate([one[2], one[1], one[0]]), rtol=1e-6)
    a.on_step(frames[4], MEAS, 1.0, False, 5)
    np.testing.assert_allclose(a.workers[0].pending.obs,
                               np.concatenate([one[4], one[3], one[2]]), rtol=1e-6)
    # A new episode never sees the last one's frames.
    a.on_step(frames[1], MEAS, -10.0, True, 6)
    a.on_step(frames[2], MEAS, 0.0, False, 0)
    np.testing.assert_allclose(a.workers[0].pending.obs, np.concatenate([one[2]] * 3),
                               rtol=1e-6)
    # The stack shapes the networks: a checkpoint loads only into the same stack.
    a.save(tmp_path / 'a.pt')
    with pytest.raises(CheckpointError, match='obs_stack'):
        agent(obs_stack=2).load(tmp_path / 'a.pt')
    assert OnlineAgent.from_file(tmp_path / 'a.pt').ppo.obs_stack == 3
    with pytest.raises(ConfigError, match='obs_stack must be >= 1'):
        agent(obs_stack=0)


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
    # switched mid-episode: the next step is not a done one, so the transition in flight
    # (step 1's action) is dropped and the chain cut after step 0's
    assert a.on_step(LAT, MEAS, 1.0, False, 2).action is not None
    assert a.workers[0].pending is None and a.learner.buffer.dones[0] == 1
    assert len(a.learner.buffer) == 1 and a.n_dropped == 1
    with pytest.raises(ConfigError, match="AgentMode: unknown value 'explore'; valid: 'train'"):
        a.set_mode('explore')
    with pytest.raises(ConfigError, match='measurement_scale'):
        OnlineAgent(TINY, OnlineConfig(measurement_scale=(1.0,)))


@pytest.mark.unit
@pytest.mark.parametrize('truncated', [False, True])
def test_a_done_step_that_arrives_after_the_switch_still_completes_its_transition(truncated):
    # Over the graph the trainer switches the mode as soon as an episode ends, and the
    # done step's latent may reach the agent after it: that must learn what in-process
    # (done step, then the switch) learns, down to the weights of the update it triggers.
    def run(switch_first):
        a = agent()
        for step in range(5):
            a.on_step(LAT * step, MEAS, 0.5 * step, False, step)
        if switch_first:
            a.set_mode('eval')
        out = a.on_step(LAT, MEAS, 2.0, True, 5, truncated=truncated)  # the 5th transition
        if not switch_first:
            a.set_mode('eval')
        assert out.action is None and a.n_dropped == 0
        assert a.learner.n_updates == 1 and out.metrics['rollout_len'] == 5
        evaluation = a.on_step(LAT, MEAS, 0.0, False, 0).action  # the next episode
        return a, evaluation

    (late, late_act), (inproc, inproc_act) = run(True), run(False)
    np.testing.assert_array_equal(late_act, inproc_act)
    for p, q in zip(late.learner.model.parameters(), inproc.learner.model.parameters(),
                    strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


@pytest.mark.unit
def test_a_switch_whose_done_step_never_comes_drops_at_the_next_episode():
    a = agent()
    a.on_step(LAT, MEAS, 0.0, False, 0)
    a.on_step(LAT, MEAS, 1.0, False, 1)
    a.set_mode('eval')
    out = a.on_step(LAT, MEAS, 0.0, False, 0)  # step 0 of the next episode instead
    assert out.warning is None and out.action is not None  # a switch's cut, not a lost done
    assert a.workers[0].pending is None and a.n_dropped == 1 and len(a.learner.buffer) == 1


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
def test_a_checkpoint_at_an_episode_end_keeps_the_rollout_and_one_mid_episode_does_not(
        tmp_path):
    a = agent(horizon=8, batch_size=8)
    for k in range(4):  # 3 transitions, the last ending the episode
        a.on_step(LAT + k, MEAS, 1.0 + k, k == 3, k)
    a.save(tmp_path / 'end.pt')
    a.on_step(LAT, MEAS, 0.0, False, 0)  # the next episode's step 0: a pending transition
    a.save(tmp_path / 'mid.pt')

    b = agent(horizon=8, batch_size=8, seed=5)
    b.load(tmp_path / 'end.pt')
    kept = b.learner.buffer
    assert len(kept) == 3 and kept.dones[2] == 1
    np.testing.assert_array_equal(kept.rewards[:3], [2.0, 3.0, 4.0])
    np.testing.assert_array_equal(kept.obs[:3], a.learner.buffer.obs[:3])
    b.load(tmp_path / 'mid.pt')
    assert len(b.learner.buffer) == 0  # its transition awaits a reward the file lacks
    # the same steps after the resume: the same update, at the same step, as the original
    for agent_ in (a, b):
        agent_.load(tmp_path / 'end.pt')
        for k in range(6):
            agent_.on_step(LAT * k, MEAS, 0.5, False, k)
    assert a.learner.n_updates == b.learner.n_updates == 1
    for k, v in a.learner.model.state_dict().items():
        assert torch.equal(v, b.learner.model.state_dict()[k]), k

    shorter = agent(horizon=2, batch_size=2)
    shorter.load(tmp_path / 'end.pt')  # 3 transitions do not fit a 2-step rollout
    assert len(shorter.learner.buffer) == 0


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


# -- several workers (one agent acting for N lockstep loops) ------------------------------

def workers_agent(n=2, **kw):
    return OnlineAgent(dataclasses.replace(TINY, **kw), workers=n)


def run_steps(a, worker, steps, first=0, now=0.0):
    """Step `worker` through `steps` consecutive steps from `first`; the last outcome."""
    out = None
    for step in range(first, first + steps):
        out = a.on_step(LAT, MEAS, 1.0, False, step, worker=worker, now=now)
    return out


@pytest.mark.unit
def test_full_worker_is_held_until_every_training_worker_fills_its_horizon():
    a = workers_agent(2)  # horizon 5
    out = run_steps(a, 0, 6)  # step 5 completes worker 0's 5th transition: stream full
    assert out.action is None and out.metrics is None and a.learner.n_updates == 0
    assert a.learner.stream_full(0) and not a.learner.stream_full(1)
    out = run_steps(a, 1, 5)
    assert out.action is not None and a.learner.n_updates == 0  # 4 transitions stored
    out = run_steps(a, 1, 1, first=5)
    # worker 1's 5th transition completes the round: one update over both streams, and
    # the held step of worker 0 is acted on with the updated policy
    assert a.learner.n_updates == 1 and out.metrics['rollout_len'] == 10
    assert out.action is not None
    assert [k for k, _ in out.released] == [0] and out.released[0][1].shape == (2,)
    assert len(a.learner.buffers[0]) == 0 and len(a.learner.buffers[1]) == 0
    # both workers hold an action in flight: their next steps store transitions again
    a.on_step(LAT, MEAS, 1.0, False, 6, worker=0)
    a.on_step(LAT, MEAS, 1.0, False, 6, worker=1)
    assert len(a.learner.buffers[0]) == 1 and len(a.learner.buffers[1]) == 1


@pytest.mark.unit
def test_a_held_step_is_never_acted_on_twice_and_a_reset_abandons_it():
    a = workers_agent(2)
    assert run_steps(a, 0, 6).action is None
    # the same step again (a resent message) while held: still nothing to send
    assert a.on_step(LAT, MEAS, 1.0, False, 5, worker=0).action is None
    # the trainer gave up on the loop and reset it: step 0 of a new episode, still full
    out = a.on_step(LAT, MEAS, 0.0, False, 0, worker=0)
    assert out.action is None and 'held' in out.warning
    out = run_steps(a, 1, 6)
    assert a.learner.n_updates == 1 and [k for k, _ in out.released] == [0]


@pytest.mark.unit
def test_evaluating_worker_does_not_hold_the_others_and_acts_with_a_frozen_policy():
    a = workers_agent(2, lr=1e-2)
    run_steps(a, 0, 3)
    a.set_mode(AgentMode.EVAL, worker=1)
    before = a.on_step(LAT, MEAS, 0.0, False, 0, worker=1).action
    # worker 0 alone fills its horizon: the update runs at once, nobody is held
    out = run_steps(a, 0, 3, first=3)
    assert a.learner.n_updates == 1 and out.action is not None
    live = a.learner.act(np.concatenate([LAT, MEAS * a._scale]), deterministic=True)
    frozen = a.on_step(LAT, MEAS, 0.0, False, 1, worker=1).action
    np.testing.assert_array_equal(frozen, before)  # the snapshot taken on entering EVAL
    assert not np.array_equal(live.action, before)  # while the networks did learn
    assert len(a.learner.buffers[1]) == 0  # evaluation stores nothing


@pytest.mark.unit
def test_a_worker_leaving_training_lets_the_held_ones_go():
    a = workers_agent(2)
    assert run_steps(a, 0, 6).action is None
    run_steps(a, 1, 3)  # worker 1 has 2 transitions and one in flight
    out = a.set_mode(AgentMode.EVAL, worker=1)
    # its transition in flight is dropped (the chain cut), its 2 transitions join the update
    assert a.learner.n_updates == 1 and out.metrics['rollout_len'] == 7
    assert [k for k, _ in out.released] == [0] and a.n_dropped == 1


@pytest.mark.unit
def test_release_stalled_updates_without_a_worker_that_stopped():
    a = workers_agent(3)
    assert run_steps(a, 0, 6, now=100.0).action is None
    assert run_steps(a, 1, 6, now=101.0).action is None
    run_steps(a, 2, 2, now=101.0)  # then worker 2's loop goes silent
    assert a.release_stalled(5.0, now=104.0) == (None, None, None, ())
    out = a.release_stalled(5.0, now=105.5)
    assert a.learner.n_updates == 1 and out.metrics['rollout_len'] == 11
    assert sorted(k for k, _ in out.released) == [0, 1] and '[2]' in out.warning
    # worker 2 comes back: its in-flight transition was dropped, so it simply goes on
    out = a.on_step(LAT, MEAS, 1.0, False, 2, worker=2)
    assert out.action is not None and out.warning is None and len(a.learner.buffers[2]) == 0


@pytest.mark.unit
def test_update_at_episode_end_is_refused_with_several_workers():
    with pytest.raises(ConfigError, match='one worker'):
        OnlineAgent(TINY, OnlineConfig(update_at_episode_end=True), workers=2)
    with pytest.raises(ConfigError, match='workers must be >= 1'):
        OnlineAgent(TINY, workers=0)


@pytest.mark.unit
def test_a_training_worker_beside_an_evaluating_one_learns_as_a_lone_agent():
    # The evaluating worker draws no noise and stores nothing, so worker 0's actions and
    # updates must be those of a one-worker agent on the same seed, step for step.
    lone, pair = agent(), workers_agent(2)
    pair.set_mode(AgentMode.EVAL, worker=1)
    for step in range(17):
        x = lone.on_step(LAT, MEAS, 0.5, False, step)
        y = pair.on_step(LAT, MEAS, 0.5, False, step, worker=0)
        pair.on_step(LAT, MEAS, 0.0, False, step, worker=1)
        np.testing.assert_array_equal(x.action, y.action)
        assert (x.metrics is None) == (y.metrics is None)
    assert lone.learner.n_updates == pair.learner.n_updates == 3
    for p, q in zip(lone.learner.model.parameters(), pair.learner.model.parameters(),
                    strict=True):
        torch.testing.assert_close(p, q, rtol=0, atol=0)


# -- observation normalisation -------------------------------------------------------------

@pytest.mark.unit
def test_obs_normalizer_tracks_mean_and_variance_and_clips():
    from curla_agent.online import ObsNormalizer

    rng = np.random.default_rng(0)
    x = rng.normal([3.0, -1.0], [2.0, 0.01], size=(5000, 2))
    norm = ObsNormalizer(2)
    for row in x:
        norm.update(row)
    np.testing.assert_allclose(norm.mean, x.mean(0), rtol=1e-6)
    np.testing.assert_allclose(norm.var, x.var(0), rtol=1e-3)
    z = np.array([norm.normalize(row) for row in x])
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-3)
    np.testing.assert_allclose(z.std(0), 1.0, rtol=1e-3)
    assert norm.normalize(np.array([1e6, -1.0]))[0] == 10.0  # clipped


@pytest.mark.unit
def test_normalizing_agent_learns_the_statistics_in_training_only_and_keeps_them(tmp_path):
    from curla_agent.online import export_policy

    a = OnlineAgent(TINY, OnlineConfig(normalize_obs=True))
    meas = [MEAS * s for s in (0.0, 0.5, 1.0, 1.5)]
    for step, m in enumerate(meas):
        a.on_step(LAT, m, 1.0, False, step)
    raw = np.stack([np.concatenate([LAT, m * a._scale]) for m in meas])
    np.testing.assert_allclose(a.obs_norm.mean, raw.mean(0), rtol=1e-3, atol=1e-6)
    # the rollout stores what the policy saw: observations normalised at their step
    # (the first one, seen alone, sits at the mean: about 0, where the raw one has 0.75)
    assert np.abs(a.learner.buffer.obs[0]).max() < 0.05 and raw[0].max() == 0.75
    count = a.obs_norm.count
    a.set_mode(AgentMode.EVAL)
    a.on_step(LAT, MEAS * 9.0, 0.0, False, 0)
    assert a.obs_norm.count == count  # evaluation reads the statistics, never moves them
    a.save(tmp_path / 'agent.pt')
    export_policy(tmp_path / 'agent.pt', tmp_path / 'policy.pt')
    for step, path in enumerate((tmp_path / 'agent.pt', tmp_path / 'policy.pt'), start=1):
        b = OnlineAgent.from_file(path)
        np.testing.assert_allclose(b.obs_norm.mean, a.obs_norm.mean)
        np.testing.assert_allclose(b.on_step(LAT, MEAS, 0.0, False, 0).action,
                                   a.on_step(LAT, MEAS, 0.0, False, step).action, atol=2e-3)
    c = OnlineAgent(TINY, OnlineConfig(normalize_obs=True))
    c.load(tmp_path / 'agent.pt')
    assert c.obs_norm.count == count
    agent().save(tmp_path / 'plain.pt')
    with pytest.raises(CheckpointError, match='observation statistics'):
        c.load(tmp_path / 'plain.pt')


@pytest.mark.unit
def test_a_linear_checkpoint_loads_into_a_wider_action_box_and_a_tanh_mapped_one_does_not(
        tmp_path):
    from curla_agent.ppo import PPOLearner

    for name in ('linear', 'clipped'):
        trained = agent(action_distribution=name)
        trained.learner.save(tmp_path / f'{name}.pt')
        brake = dataclasses.replace(TINY, action_distribution=name, action_low=(-1.0, -0.25))
        if name == 'linear':
            # Its mean is in action units: the same weights, the same raw action.
            widened = PPOLearner(brake)
            widened.load(tmp_path / 'linear.pt')
            obs = np.concatenate([LAT, MEAS])
            assert widened.value(obs) == pytest.approx(trained.learner.value(obs))
        else:
            # A tanh-mapped mean means another action in another box.
            with pytest.raises(CheckpointError, match='action_low'):
                PPOLearner(brake).load(tmp_path / 'clipped.pt')
    three = dataclasses.replace(TINY, action_distribution='linear', action_low=(-1.0, 0.0, -1.0),
                                action_high=(1.0, 1.0, 1.0))
    wide = PPOLearner(three)
    wide.load(tmp_path / 'linear.pt')  # a brake added (test_ppo_update: widen)
    wide.save(tmp_path / 'three.pt')
    with pytest.raises(CheckpointError, match='action_low'):  # fewer actions: never
        PPOLearner(dataclasses.replace(TINY, action_distribution='linear')).load(
            tmp_path / 'three.pt')


@pytest.mark.unit
def test_the_range_sensor_adds_two_measurements_and_a_stage1_policy_loads_blind_to_them(
        tmp_path):
    from curla_agent.online import CLOSING_SCALE_MPS, agent_configs
    from curla_agent.ppo import PPOLearner
    from curla_sim.types import RANGE_M

    ppo, online = agent_configs({'range_sensor': True, 'obs_stack': 2})
    assert ppo.n_measurements == 5 and ppo.obs_dim == 2 * (ppo.z_dim + 5)
    assert online.measurement_scale[3:] == (1.0 / RANGE_M, 1.0 / CLOSING_SCALE_MPS)
    assert agent_configs({})[0].n_measurements == 3
    with pytest.raises(ConfigError, match='range_sensor'):
        agent_configs({'range_sensor': 'yes'})

    blind = dataclasses.replace(TINY, obs_stack=2, action_distribution='linear')
    trained = PPOLearner(blind)
    trained.save(tmp_path / 'stage1.pt')
    ranged = PPOLearner(dataclasses.replace(blind, n_measurements=5))
    ranged.load(tmp_path / 'stage1.pt')
    rng = np.random.default_rng(0)
    for _ in range(5):
        frames = [rng.normal(size=7).astype(np.float32) for _ in range(2)]
        ranges = [rng.normal(size=2).astype(np.float32) for _ in range(2)]
        old = np.concatenate(frames)  # newest first, (latent, measurements) each
        new = np.concatenate([np.concatenate([f, r]) for f, r in zip(frames, ranges,
                                                                       strict=True)])
        # whatever the range reads, the policy and value are the stage-1 ones
        assert ranged.value(new) == pytest.approx(trained.value(old), abs=1e-6)
        np.testing.assert_allclose(ranged.act(new, deterministic=True).action,
                                   trained.act(old, deterministic=True).action, atol=1e-6)
    weight = ranged.model.pi_body[0].weight.detach().numpy()
    assert not weight[:, [7, 8, 16, 17]].any() and weight[:, [0, 6, 9, 15]].all()
    # fewer measurements than saved: never
    ranged.save(tmp_path / 'ranged.pt')
    with pytest.raises(CheckpointError, match='n_measurements'):
        PPOLearner(blind).load(tmp_path / 'ranged.pt')
