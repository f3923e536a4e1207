"""The Beta policy (`action_distribution='beta'`, Chou et al. 2017): sampling, densities,
evaluation action, initial state, determinism, files, and a learning check."""

import dataclasses
import math

import numpy as np
import pytest
import torch
from test_ppo_update import fill, train_throttle_bandit  # the PPO tests' fillers

from curla_agent.errors import CheckpointError, CurlaAgentError
from curla_agent.ppo import PPOConfig, PPOLearner, ppo_loss
from curla_agent.ppo.policy import BETA_EPS, sample_beta, sample_gamma

torch.set_num_threads(1)

TINY = PPOConfig(z_dim=4, n_measurements=2, pi_hidden=(8,), vf_hidden=(8,), horizon=16,
                 batch_size=4, epochs=2, action_distribution='beta')
LOW, HIGH = np.array([-1.0, 0.0]), np.array([1.0, 1.0])
OBS = np.ones(6, np.float32)


def with_concentrations(learner, alpha, beta):
    """Make the policy Beta(alpha, beta) in every state: a zero head with biases
    softplus^-1(alpha - 1), softplus^-1(beta - 1) (a very negative bias gives 1)."""
    def inverse(c):
        return [math.log(math.expm1(x - 1.0)) if x > 1.0 else -50.0 for x in c]

    head = learner.model.mean_head
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.tensor(inverse(alpha) + inverse(beta)))
    return learner


def ks_distance(a, b) -> float:
    """Two-sample Kolmogorov-Smirnov statistic sup |F_a - F_b|."""
    a, b = np.sort(a), np.sort(b)
    grid = np.concatenate([a, b])
    cdf_a = np.searchsorted(a, grid, side='right') / len(a)
    cdf_b = np.searchsorted(b, grid, side='right') / len(b)
    return float(np.abs(cdf_a - cdf_b).max())


def ks_critical(n: int, m: int) -> float:
    """The two-sample KS statistic's 0.1 % critical value, c(0.001) = 1.949."""
    return 1.949 * math.sqrt((n + m) / (n * m))


def reference():
    """numpy's own Gamma and Beta samplers (an independent implementation), seeded."""
    return np.random.default_rng(12345)


@pytest.mark.unit
@pytest.mark.parametrize('k', [1.0, 1.0 + math.log(2.0), 3.0, 40.0])
def test_sample_gamma_has_the_gamma_distribution(k):
    n = 20_000
    x = sample_gamma(np.full(n, k), torch.Generator().manual_seed(7))
    assert x.shape == (n,) and np.all(x > 0)
    # Gamma(k, 1): mean k, variance k, fourth central moment 3k^2 + 6k
    assert abs(x.mean() - k) < 4 * math.sqrt(k / n)
    assert abs(x.var() - k) < 4 * math.sqrt((2 * k * k + 6 * k) / n)
    # the whole distribution against numpy's Gamma sampler
    want = reference().gamma(k, size=500_000)
    assert ks_distance(x, want) < ks_critical(n, len(want))


@pytest.mark.unit
def test_sample_gamma_is_a_function_of_the_generator_alone():
    k = np.array([1.0, 1.7, 5.0, 100.0])
    a = sample_gamma(k, torch.Generator().manual_seed(3))
    torch.manual_seed(0)  # the global RNG plays no part
    b = sample_gamma(k, torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(a, b)
    g = torch.Generator().manual_seed(3)
    sample_gamma(k, g)
    assert not np.array_equal(sample_gamma(k, g), a)  # the stream moves on


@pytest.mark.unit
def test_sample_beta_has_the_beta_distribution():
    n, alpha, beta = 20_000, 2.5, 1.3
    x = sample_beta(np.full(n, alpha), np.full(n, beta), torch.Generator().manual_seed(1))
    assert np.all((x > 0) & (x < 1))
    want = reference().beta(alpha, beta, size=500_000)
    assert ks_distance(x, want) < ks_critical(n, len(want))


@pytest.mark.unit
def test_learner_samples_in_the_box_with_the_moments_of_its_beta():
    alpha, beta = np.array([2.5, 1.0]), np.array([1.3, 4.0])
    learner = with_concentrations(PPOLearner(TINY), alpha, beta)
    acts = [learner.act(OBS) for _ in range(4000)]
    raw = np.array([a.raw_action for a in acts], np.float64)
    action = np.array([a.action for a in acts], np.float64)
    assert np.all((raw >= np.float32(BETA_EPS)) & (raw <= np.float32(1 - BETA_EPS)))
    assert np.all((action >= LOW) & (action <= HIGH))
    np.testing.assert_allclose(action, LOW + raw * (HIGH - LOW), rtol=0, atol=1e-6)
    mean = alpha / (alpha + beta)
    var = alpha * beta / ((alpha + beta) ** 2 * (alpha + beta + 1))
    n = len(raw)
    assert np.all(np.abs(raw.mean(0) - mean) < 4 * np.sqrt(var / n))
    # the sample variance has a std of about var * sqrt(2 / n) (1.6 % here): 4 of those
    np.testing.assert_allclose(raw.var(0), var, rtol=0.09)
    for j in range(2):
        want = reference().beta(alpha[j], beta[j], size=500_000)
        assert ks_distance(raw[:, j], want) < ks_critical(n, len(want)), j


@pytest.mark.unit
def test_log_prob_and_entropy_are_those_of_torchs_beta():
    # Beta(2, 1) has density 2x and entropy -ln 2 + psi(3) - psi(2) = 1/2 - ln 2
    learner = with_concentrations(PPOLearner(TINY), [2.0, 2.0], [1.0, 1.0])
    act = learner.act(OBS)
    x = act.raw_action.astype(np.float64)
    assert act.log_prob == pytest.approx(2 * math.log(2.0) + np.log(x).sum(), abs=1e-5)
    obs = torch.from_numpy(OBS)[None].repeat(3, 1)
    dist = learner.model.distribution(obs)
    assert isinstance(dist, torch.distributions.Beta)
    actions = torch.from_numpy(act.raw_action)[None].repeat(3, 1)
    old = torch.full((3,), act.log_prob)
    _, terms = ppo_loss(learner.model, obs, actions, old, torch.ones(3), torch.zeros(3),
                        learner.config)
    assert float(terms['entropy'].detach()) == pytest.approx(2 * (0.5 - math.log(2.0)), abs=1e-5)
    assert float(terms['approx_kl']) == pytest.approx(0.0, abs=1e-6)  # ratio 1

    # Any concentrations: the stored log-prob is torch's Beta log-prob of the stored sample.
    learner = PPOLearner(dataclasses.replace(TINY, seed=4))
    rng = np.random.default_rng(0)
    for _ in range(20):
        obs = rng.standard_normal(6).astype(np.float32)
        act = learner.act(obs)
        alpha, beta = learner.model.concentrations(torch.from_numpy(obs)[None])
        want = torch.distributions.Beta(alpha, beta).log_prob(
            torch.from_numpy(act.raw_action)[None]).sum()
        assert act.log_prob == pytest.approx(float(want), abs=1e-5)


@pytest.mark.unit
def test_log_prob_stays_finite_at_the_edges():
    # alpha = beta = 1: x = 0 or 1 would give 0 * log 0; the sample is clamped first
    learner = with_concentrations(PPOLearner(TINY), [1.0, 30.0], [1.0, 1.0])
    acts = [learner.act(OBS) for _ in range(200)]
    assert all(np.isfinite(a.log_prob) for a in acts)
    assert max(a.raw_action[1] for a in acts) <= np.float32(1 - BETA_EPS)
    for a in acts[:16]:
        learner.add(OBS, a.raw_action, a.log_prob, a.value, 1.0, done=True)
    metrics = learner.update()
    assert all(np.isfinite(metrics[k]) for k in ('policy_loss', 'entropy', 'approx_kl'))


@pytest.mark.unit
def test_evaluation_action_is_the_box_mapped_mean_either_way():
    learner = PPOLearner(dataclasses.replace(TINY, seed=2))
    x = torch.from_numpy(OBS)[None]
    alpha, beta = (c[0].detach().numpy().astype(np.float64)
                   for c in learner.model.concentrations(x))
    want = LOW + alpha / (alpha + beta) * (HIGH - LOW)
    for expected in (None, True, False):  # E[a] exactly: 'expected' and 'mean' coincide
        act = learner.act(OBS, True, expected=expected)
        np.testing.assert_allclose(act.action, want, rtol=0, atol=1e-6)
        np.testing.assert_allclose(act.raw_action, alpha / (alpha + beta), rtol=0, atol=1e-6)
        assert math.isnan(act.log_prob)
    # ... and it is the mean of what training samples
    sampled = np.array([learner.act(OBS).action for _ in range(3000)], np.float64)
    spread = learner.model.std(x)[0].detach().numpy()
    assert np.all(np.abs(sampled.mean(0) - want) < 4 * spread / math.sqrt(len(sampled)))


@pytest.mark.unit
@pytest.mark.parametrize('weight_init, tolerance', [('reference', 0.3), ('orthogonal', 0.03)])
def test_a_zero_head_starts_at_one_plus_ln2_with_either_init(weight_init, tolerance):
    cfg = PPOConfig(action_distribution='beta', weight_init=weight_init)  # Table 2 sizes
    model = PPOLearner(cfg).model
    assert model.log_std is None and 'log_std' not in model.state_dict()
    assert model.mean_head.out_features == 2 * cfg.action_dim
    obs = torch.randn(256, cfg.obs_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        alpha, beta = model.concentrations(obs)
        assert float((alpha - 1 - math.log(2)).abs().max()) < tolerance
        assert float((beta - 1 - math.log(2)).abs().max()) < tolerance
        assert float((alpha / (alpha + beta) - 0.5).abs().max()) < tolerance / 4
        model.mean_head.weight.zero_()
        model.mean_head.bias.zero_()
        alpha, beta = model.concentrations(obs)
    torch.testing.assert_close(alpha, torch.full_like(alpha, 1 + math.log(2)))
    torch.testing.assert_close(beta, torch.full_like(beta, 1 + math.log(2)))
    # std of Beta(c, c) is 1 / (2 sqrt(2c + 1)), times the box width (2, 1)
    std = 1 / (2 * math.sqrt(2 * (1 + math.log(2)) + 1))
    torch.testing.assert_close(model.std(obs[:1]), torch.tensor([[2 * std, std]]))
    with pytest.raises(CurlaAgentError, match='std.. needs the observations'):
        model.std()


@pytest.mark.unit
def test_update_reports_the_std_of_the_env_action():
    learner = PPOLearner(TINY)
    rng = np.random.default_rng(5)
    observations = rng.standard_normal((TINY.horizon, 6)).astype(np.float32)
    for obs in observations:
        act = learner.act(obs)
        learner.add(obs, act.raw_action, act.log_prob, act.value, float(rng.random()), True)
    metrics = learner.update()
    with torch.no_grad():
        want = float(learner.model.std(torch.from_numpy(observations)).mean())
    assert metrics['std'] == pytest.approx(want, rel=1e-6)
    assert 0.1 < metrics['std'] < 0.5 and np.isfinite(metrics['entropy'])


@pytest.mark.unit
def test_same_seed_same_actions_and_a_checkpoint_resumes_the_stream(tmp_path):
    def stream(learner, n=30):
        return [(a.raw_action.tolist(), a.log_prob)
                for a in (learner.act(OBS) for _ in range(n))]

    assert stream(PPOLearner(TINY)) == stream(PPOLearner(TINY))
    assert stream(PPOLearner(TINY)) != stream(PPOLearner(dataclasses.replace(TINY, seed=1)))
    a = PPOLearner(TINY)
    a.update(fill(a))
    stream(a, 7)
    path = a.save(tmp_path / 'agent.pt')
    b = PPOLearner(dataclasses.replace(TINY, seed=99))
    b.load(path)
    assert stream(a) == stream(b)
    assert a.update(fill(a, seed=3)) == b.update(fill(b, seed=3))
    for (name, p), q in zip(a.model.named_parameters(), b.model.parameters(), strict=True):
        assert torch.equal(p, q), name


@pytest.mark.unit
def test_checkpoint_and_policy_file_round_trip(tmp_path):
    from curla_agent.online import OnlineAgent, export_policy

    live = OnlineAgent(PPOConfig(seed=3, horizon=16, batch_size=8, epochs=1,
                                 action_distribution='beta'))
    rng = np.random.default_rng(1)
    obs = rng.standard_normal((17, live.ppo.obs_dim)).astype(np.float32)
    for t in range(16):
        act = live.learner.act(obs[t])
        live.learner.add(obs[t], act.raw_action, act.log_prob, act.value, 1.0, done=False)
    live.learner.update(obs[16])
    checkpoint = live.save(tmp_path / 'agent.pt')
    policy = export_policy(checkpoint, tmp_path / 'policy.pt', info={'note': 'beta'})

    probe = rng.standard_normal((8, live.ppo.obs_dim)).astype(np.float32)

    def actions(agent):
        return np.stack([agent.learner.act(o, deterministic=True).action for o in probe])

    fp32, fp16 = OnlineAgent.from_file(checkpoint), OnlineAgent.from_file(policy)
    assert fp32.ppo.action_distribution.value == fp16.ppo.action_distribution.value == 'beta'
    np.testing.assert_array_equal(actions(fp32), actions(live))
    np.testing.assert_allclose(actions(fp16), actions(live), atol=1e-2, rtol=0)
    assert fp16.policy_info['note'] == 'beta'
    # a Beta checkpoint does not load into a Gaussian learner, nor the other way round
    with pytest.raises(CheckpointError, match='action_distribution=beta vs clipped'):
        PPOLearner(PPOConfig()).load(checkpoint)
    gaussian = PPOLearner(PPOConfig()).save(tmp_path / 'gaussian.pt')
    with pytest.raises(CheckpointError, match='action_distribution=clipped vs beta'):
        PPOLearner(PPOConfig(action_distribution='beta')).load(gaussian)


@pytest.mark.unit
def test_beta_policy_learns_a_one_step_bandit():
    """Reward -10 (throttle - 0.85)^2, every step an episode: the mean throttle climbs from
    mid-box to near 0.85 (with lr 3e-3 it passes 0.75 after 4-5 updates; 12 allowed)."""
    cfg = dataclasses.replace(TINY, pi_hidden=(16,), vf_hidden=(16,), horizon=64,
                              batch_size=16, epochs=4, lr=3e-3)
    learner = PPOLearner(cfg)
    assert learner.act(OBS, True).action[1] == pytest.approx(0.5, abs=0.05)
    train_throttle_bandit(learner, OBS, target=0.85, updates=12)
    throttle = float(learner.act(OBS, True).action[1])
    assert 0.75 < throttle < 0.95
