"""gSDE (`sde_sample_freq` > 0): the noise matrix, its schedule, the density the loss
differentiates, the evaluation action, determinism, checkpoints, and a learning check."""

import dataclasses

import numpy as np
import pytest
import torch
from test_ppo_update import fill, train_throttle_bandit  # the PPO tests' fillers

from curla_agent.errors import CheckpointError, ConfigError
from curla_agent.ppo import PPOConfig, PPOLearner
from curla_agent.ppo.learner import expected_clipped_action
from curla_agent.ppo.policy import SDE_VAR_EPS

pytestmark = pytest.mark.unit
torch.set_num_threads(1)

SDE = PPOConfig(z_dim=4, n_measurements=2, pi_hidden=(8,), vf_hidden=(8,), horizon=16,
                batch_size=4, epochs=2, action_distribution='linear',
                weight_init='orthogonal', initial_std=0.3, sde_sample_freq=4)
RNG = np.random.default_rng(0)
OBS = RNG.standard_normal((3, 6)).astype(np.float32)


def hidden_and_mean(learner, obs):
    with torch.no_grad():
        x = torch.from_numpy(obs).reshape(1, -1)
        h = learner.model.pi_body(x)
        return h[0], learner.model.mean_of(h)[0]


def test_the_noise_is_the_hidden_layer_times_one_matrix_held_for_k_samples():
    learner = PPOLearner(SDE)
    assert learner.model.log_std.shape == (8, 2)
    noises, matrices = [], []
    for t in range(9):
        obs = OBS[t % 3]
        act = learner.act(obs)
        h, mean = hidden_and_mean(learner, obs)
        noises.append(torch.from_numpy(act.raw_action) - mean)
        theta = learner._sde_noise[0]
        matrices.append(theta)
        np.testing.assert_allclose(noises[-1], h @ theta, atol=1e-6)
    # samples 0-3 share one matrix, 4-7 the next, 8 a third: the same state gets the
    # same noise within a draw (samples 0 and 3) and another one in the next (6)
    assert all(m is matrices[0] for m in matrices[:4])
    assert all(m is matrices[4] for m in matrices[4:8]) and matrices[8] is not matrices[4]
    np.testing.assert_allclose(noises[3], noises[0], atol=1e-6)
    assert not torch.allclose(noises[6], noises[0], atol=1e-3)
    # the entries are N(0, sigma^2): sigma 0.3 here
    draws = torch.stack([learner._sde_matrix(0) for _ in range(4 * 500)][::4])
    assert float(draws.std()) == pytest.approx(0.3, rel=0.05)
    # an update draws anew
    learner.update(fill(learner))
    assert learner._sde_noise == [None] and learner._sde_age == [0]


def test_the_stored_log_prob_is_the_density_the_loss_differentiates():
    learner = PPOLearner(SDE)
    for obs in OBS:
        act = learner.act(obs)
        with torch.no_grad():
            dist = learner.model.distribution(torch.from_numpy(obs)[None])
            want = float(dist.log_prob(torch.from_numpy(act.raw_action)[None]).sum())
        assert act.log_prob == pytest.approx(want, abs=1e-4)


def test_the_spread_is_that_of_the_matrix_over_its_draws():
    # with a new matrix every sample, the raw actions of one state are N(mean, h^2 sigma^2)
    learner = PPOLearner(dataclasses.replace(SDE, sde_sample_freq=1))
    with torch.no_grad():
        learner.model.log_std[:, 1] -= 1.0  # a different sigma per action
    raws = np.stack([learner.act(OBS[0]).raw_action for _ in range(4000)])
    h, mean = hidden_and_mean(learner, OBS[0])
    with torch.no_grad():
        want = torch.sqrt((h ** 2) @ (2 * learner.model.log_std).exp() + SDE_VAR_EPS)
        assert torch.allclose(learner.model.std(torch.from_numpy(OBS[0])[None])[0], want)
    np.testing.assert_allclose(raws.mean(0), mean, atol=4 * want.max() / np.sqrt(4000))
    np.testing.assert_allclose(raws.std(0), want, rtol=0.05)
    assert want[1] < 0.5 * want[0]


def test_evaluation_acts_with_the_expected_clipped_action_of_the_state_spread():
    learner = PPOLearner(SDE)
    with torch.no_grad():
        learner.model.mean_head.bias.copy_(torch.tensor([0.9, 0.05]))
    for obs in OBS:
        h, mean = hidden_and_mean(learner, obs)
        with torch.no_grad():
            std = learner.model.sde_std(h[None])[0]
        want = expected_clipped_action(mean, std, torch.tensor([-1.0, 0.0]),
                                       torch.tensor([1.0, 1.0]))
        got = learner.act(obs, deterministic=True).action
        np.testing.assert_allclose(got, want, atol=1e-6)
        assert not np.allclose(got, np.clip(mean.numpy(), [-1, 0], [1, 1]), atol=1e-3)


def test_the_loss_trains_sigma_and_no_gradient_reaches_the_body_through_the_spread():
    learner = PPOLearner(SDE)
    obs = torch.from_numpy(OBS)
    with torch.no_grad():
        act = torch.from_numpy(np.stack([learner.act(o).raw_action for o in OBS]))
    dist = learner.model.distribution(obs)
    dist.log_prob(act).sum().backward()
    assert learner.model.log_std.grad.abs().sum() > 0
    body_grad = [p.grad.clone() for p in learner.model.pi_body.parameters()]
    learner.model.zero_grad()
    # the spread alone: its gradient stops at the hidden layer
    learner.model.std(obs).sum().backward()
    assert learner.model.log_std.grad.abs().sum() > 0
    assert all(p.grad is None or not p.grad.any() for p in learner.model.pi_body.parameters())
    assert any(g.any() for g in body_grad)  # through the mean it does


def test_same_seed_same_samples_and_a_checkpoint_resumes_mid_matrix(tmp_path):
    def stream(learner, n=10):
        return [learner.act(OBS[t % 3]).raw_action.tolist() for t in range(n)]

    assert stream(PPOLearner(SDE)) == stream(PPOLearner(SDE))
    assert stream(PPOLearner(SDE)) != stream(PPOLearner(dataclasses.replace(SDE, seed=1)))
    a = PPOLearner(SDE)
    a.update(fill(a))
    fill(a, seed=2, n=7)  # 7 samples: 3 into the second matrix
    path = a.save(tmp_path / 'agent.pt', rollouts=True)
    b = PPOLearner(dataclasses.replace(SDE, seed=99))
    b.load(path)
    assert stream(a) == stream(b)
    assert a.update(fill(a, seed=3, n=9)) == b.update(fill(b, seed=3, n=9))


def test_a_second_stream_has_its_own_matrix():
    learner = PPOLearner(SDE, streams=2)
    h, mean = hidden_and_mean(learner, OBS[0])
    n0 = torch.from_numpy(learner.act(OBS[0], stream=0).raw_action) - mean
    n1 = torch.from_numpy(learner.act(OBS[0], stream=1).raw_action) - mean
    assert not torch.allclose(n0, n1)
    again = torch.from_numpy(learner.act(OBS[0], stream=0).raw_action) - mean
    np.testing.assert_allclose(again, n0, atol=1e-6)  # stream 0's matrix, unchanged


def test_bad_settings_and_mismatched_checkpoints_are_refused(tmp_path):
    with pytest.raises(ConfigError, match='sde_sample_freq must be >= 0'):
        dataclasses.replace(SDE, sde_sample_freq=-1)
    with pytest.raises(ConfigError, match='sde_sample_freq needs a Gaussian policy'):
        dataclasses.replace(SDE, action_distribution='beta')
    plain = PPOLearner(dataclasses.replace(SDE, sde_sample_freq=0)).save(tmp_path / 'p.pt')
    with pytest.raises(CheckpointError, match='sde_sample_freq=0 vs 4'):
        PPOLearner(SDE).load(plain)
    sde = PPOLearner(SDE).save(tmp_path / 's.pt')
    PPOLearner(dataclasses.replace(SDE, sde_sample_freq=8)).load(sde)  # another k loads


def test_a_gsde_policy_learns_a_one_step_bandit():
    """Reward -10 (throttle - 0.7)^2, every step an episode: the evaluation throttle climbs
    from about 0.15 past 0.6 in 6 updates (seen: 0.64 after 3), and the throttle's sigma
    column shrinks, as a reward that costs spread asks. Its spread in the state may still
    grow: the hidden layer grows as the mean learns (no gradient of the spread reaches it),
    which is gSDE's way (SB3's learn_features=False)."""
    cfg = dataclasses.replace(SDE, pi_hidden=(16,), vf_hidden=(16,), horizon=64,
                              batch_size=16, epochs=4, lr=3e-3)
    learner = PPOLearner(cfg)
    obs = OBS[0]
    assert learner.act(obs, True).action[1] < 0.4
    sigma0 = learner.model.log_std.detach().exp()[:, 1].clone()
    train_throttle_bandit(learner, obs, target=0.7, updates=6)
    assert float(learner.act(obs, True).action[1]) > 0.6
    sigma = learner.model.log_std.detach().exp()[:, 1]
    assert float(sigma.norm()) < 0.95 * float(sigma0.norm())
