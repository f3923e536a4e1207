import dataclasses

import numpy as np
import pytest
import torch

from curla_agent.errors import CheckpointError, ConfigError, CurlaAgentError
from curla_agent.ppo import (
    PPOConfig,
    PPOLearner,
    clipped_surrogate,
    explained_variance,
    normalize_advantages,
    ppo_loss,
)
from curla_agent.ppo.config import ActionDistribution
from curla_agent.ppo.learner import expected_clipped_action
from curla_agent.ppo.update import LOSS_TERMS

torch.set_num_threads(1)

TINY = PPOConfig(z_dim=4, n_measurements=2, pi_hidden=(8,), vf_hidden=(8,), horizon=16,
                 batch_size=4, epochs=2)


def fill(learner, seed=1, n=None):
    rng = np.random.default_rng(seed)
    n = learner.config.horizon if n is None else n
    for t in range(n):
        obs = rng.standard_normal(learner.config.obs_dim).astype(np.float32)
        act = learner.act(obs)
        learner.add(obs, act.raw_action, act.log_prob, act.value, float(rng.random()),
                    done=(t % 7 == 6))
    return rng.standard_normal(learner.config.obs_dim).astype(np.float32)


def train_throttle_bandit(learner, obs, target, updates):
    """`updates` rollouts of one-step episodes in state `obs`, reward -10 (throttle - target)^2."""
    for _ in range(updates):
        for _ in range(learner.config.horizon):
            act = learner.act(obs)
            reward = -10.0 * (float(act.action[1]) - target) ** 2
            learner.add(obs, act.raw_action, act.log_prob, act.value, reward, done=True)
        learner.update()


@pytest.mark.unit
def test_clipped_surrogate_hand_cases():
    ratio = torch.tensor([1.5, 0.5, 1.0, 1.1, 0.5, 1.5], requires_grad=True)
    adv = torch.tensor([1.0, 1.0, -1.0, -1.0, -1.0, -1.0])
    # per sample -A*r: [-1.5, -0.5, 1.0, 1.1, 0.5, 1.5]; -A*clip(r): [-1.2, -0.8, 1.0, 1.1,
    # 0.8, 1.2]; max: [-1.2, -0.5, 1.0, 1.1, 0.8, 1.5] -> mean 2.7 / 6
    loss = clipped_surrogate(ratio, adv, 0.2)
    assert float(loss.detach()) == pytest.approx(0.45)
    loss.backward()
    # clipped where the objective would gain (1.5 with A>0; 0.5 with A<0): no gradient
    np.testing.assert_allclose(ratio.grad, [0, -1 / 6, 1 / 6, 1 / 6, 0, 1 / 6], atol=1e-7)


@pytest.mark.unit
def test_ppo_loss_hand_case_at_the_mean():
    """Actions at the mean, old log-probs equal to the new: every term by hand."""
    cfg = dataclasses.replace(TINY, value_coef=0.5, entropy_coef=0.1)
    model = PPOLearner(cfg).model
    obs = torch.randn(4, cfg.obs_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        actions = model.mean(obs)
        value = model.value(obs)
    log_std = model.log_std.detach()
    # z = 0: log pi = -sum(log sigma) - 2 * log(2 pi) / 2 for 2 actions
    old = torch.full((4,), float(-log_std.sum() - np.log(2 * np.pi)))
    adv = torch.tensor([1.0, -2.0, 0.5, 0.5])
    returns = value + torch.tensor([1.0, -1.0, 2.0, 0.0])
    loss, terms = ppo_loss(model, obs, actions, old, adv, returns, cfg)
    got = {name: term.item() for name, term in terms.items()}
    entropy = float(2 * 0.5 * np.log(2 * np.pi * np.e) + log_std.sum())
    assert got['policy_loss'] == pytest.approx(0.0, abs=1e-6)  # -mean(A) = 0
    assert got['value_loss'] == pytest.approx(1.5, rel=1e-6)  # (1 + 1 + 4 + 0) / 4
    assert got['entropy'] == pytest.approx(entropy, rel=1e-6)
    assert got['approx_kl'] == pytest.approx(0.0, abs=1e-6)
    assert got['clip_fraction'] == 0.0
    assert loss.item() == pytest.approx(0.5 * 1.5 - 0.1 * entropy, rel=1e-5)
    # d loss / d log sigma_j at z = 0: sum_i g_i (z^2 - 1) - c_e with g_i = A_i / 4:
    # mean(A) - c_e = -0.1
    loss.backward()
    np.testing.assert_allclose(model.log_std.grad, [-0.1, -0.1], atol=1e-6)


@pytest.mark.unit
def test_advantages_normalized_per_rollout():
    out = normalize_advantages(np.array([1.0, 2.0, 3.0, 6.0]))
    # mean 3, population std sqrt(3.5)
    np.testing.assert_allclose(out, np.array([-2, -1, 0, 3]) / np.sqrt(3.5), rtol=1e-6)


def autograd_loss(head, value, log_std, actions, old_log_probs, adv, returns, config):
    """The PPO loss written with torch ops, differentiated by autograd: the oracle."""
    if config.action_distribution is ActionDistribution.BETA:
        # alpha = 1 + softplus(h_alpha), beta = 1 + softplus(h_beta); log_std is None
        alpha, beta = (1 + torch.nn.functional.softplus(head)).chunk(2, -1)
        normal = torch.distributions.Beta(alpha, beta)
    else:
        if config.action_distribution is ActionDistribution.SQUASHED:
            mean = head
        else:
            low, high = torch.tensor(config.action_low), torch.tensor(config.action_high)
            mean = low + (torch.tanh(head) + 1) / 2 * (high - low)
        normal = torch.distributions.Normal(mean, log_std.exp())
    log_ratio = normal.log_prob(actions).sum(-1) - old_log_probs
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * adv, ratio.clamp(1 - config.clip_eps, 1 + config.clip_eps) * adv)
    policy_loss = -surrogate.mean()
    value_loss = ((value - returns) ** 2).mean()
    entropy = normal.entropy().sum(-1).mean()
    loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
    approx_kl = ((ratio - 1) - log_ratio).mean()
    clip_fraction = ((ratio - 1).abs() > config.clip_eps).double().mean()
    return loss, [policy_loss, value_loss, entropy, approx_kl, clip_fraction, loss]


LOG_RATIOS = [-0.7, -0.3, -0.1, 0.0, 0.05, 0.1, 0.15, 0.3]


@pytest.mark.unit
@pytest.mark.parametrize('distribution', ['clipped', 'squashed', 'beta'])
def test_loss_matches_the_loss_written_with_the_head(distribution):
    """ppo_loss against the same loss spelled out from the mean head (the oracle above)."""
    cfg = dataclasses.replace(TINY, action_distribution=distribution, value_coef=0.7,
                              entropy_coef=0.05)
    model = PPOLearner(cfg).model
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(64, cfg.obs_dim, generator=g)
    # Old log-probs chosen so the ratios are exp(LOG_RATIOS), 8 times over: 3 of each 8
    # (0.497, 0.741 below 1 - 0.2; 1.350 above 1 + 0.2) lie outside the clip range.
    log_ratios = torch.tensor(LOG_RATIOS).repeat(8)
    with torch.no_grad():
        dist = model.distribution(obs)
        if distribution == 'beta':  # raw Beta actions lie in (0, 1)
            actions = torch.rand(64, 2, generator=g).clamp(1e-3, 1 - 1e-3)
        else:
            actions = dist.mean + 0.6 * torch.randn(64, 2, generator=g)
        old = dist.log_prob(actions).sum(-1) - log_ratios
    adv, returns = torch.randn(64, generator=g), torch.randn(64, generator=g)
    _, terms = ppo_loss(model, obs, actions, old, adv, returns, cfg)
    head = model.mean_head(model.pi_body(obs))
    _, expected = autograd_loss(head, model.value(obs), model.log_std, actions, old, adv,
                                returns, cfg)
    assert float(terms['clip_fraction']) == 24 / 64
    # k3 KL: mean(exp(x) - 1 - x) over LOG_RATIOS = (0.196585 + 0.040818 + 0.004837 + 0
    # + 0.001271 + 0.005171 + 0.011834 + 0.049859) / 8
    assert float(terms['approx_kl']) == pytest.approx(0.0387970, abs=1e-5)
    got = [float(terms[name]) for name in LOSS_TERMS]
    np.testing.assert_allclose(got, [float(x.detach()) for x in expected], rtol=1e-5,
                               atol=1e-6)


def autograd_update(learner, optimizer, last_obs):
    """One update done the plain way: autograd through the torch modules, and an Adam over
    the separate parameters."""
    from curla_agent.ppo.buffer import compute_gae

    cfg, model, buf = learner.config, learner.model, learner.buffer
    n = len(buf)
    last_value = 0.0 if buf.dones[n - 1] else learner.value(last_obs)
    adv, ret = compute_gae(buf.rewards[:n], buf.values[:n], buf.dones[:n], last_value,
                           cfg.gamma, cfg.gae_lambda)
    obs, actions = torch.from_numpy(buf.obs[:n]), torch.from_numpy(buf.actions[:n])
    old = torch.from_numpy(buf.log_probs[:n])
    adv = torch.from_numpy(normalize_advantages(adv.astype(np.float32)))
    ret = torch.from_numpy(ret.astype(np.float32))
    for _ in range(cfg.epochs):
        order = torch.randperm(n, generator=learner.generator)
        for start in range(0, n, cfg.batch_size):
            i = order[start:start + cfg.batch_size]
            head = model.mean_head(model.pi_body(obs[i]))
            loss, _ = autograd_loss(head, model.value(obs[i]), model.log_std, actions[i],
                                    old[i], adv[i], ret[i], cfg)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if cfg.max_grad_norm > 0.0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.max_grad_norm)
            optimizer.step()
    buf.clear()


@pytest.mark.unit
@pytest.mark.parametrize('distribution, max_grad_norm', [('clipped', 0.0), ('squashed', 0.0),
                                                         ('beta', 0.0), ('clipped', 0.05)])
def test_update_matches_autograd_update(distribution, max_grad_norm):
    cfg = dataclasses.replace(TINY, action_distribution=distribution, pi_hidden=(8, 5),
                              lr=1e-2, max_grad_norm=max_grad_norm)
    fast, slow = PPOLearner(cfg), PPOLearner(cfg)
    adam = torch.optim.Adam(slow.model.parameters(), lr=cfg.lr)
    for seed in (1, 2):  # two updates: the second starts from moved weights and Adam state
        fast.update(fill(fast, seed=seed))
        autograd_update(slow, adam, fill(slow, seed=seed))
    moved, start = 0.0, PPOLearner(cfg).model.state_dict()
    for (name, a), b in zip(fast.model.named_parameters(), slow.model.parameters(), strict=True):
        np.testing.assert_allclose(a.detach(), b.detach(), rtol=1e-4, atol=1e-5, err_msg=name)
        moved = max(moved, float((a.detach() - start[name]).abs().max()))
    assert moved > 1e-3  # the updates did change the weights


@pytest.mark.unit
def test_table2_defaults_and_shapes():
    cfg = PPOConfig()
    assert (cfg.batch_size, cfg.entropy_coef, cfg.gae_lambda, cfg.initial_std, cfg.epochs,
            cfg.gamma, cfg.value_coef, cfg.lr, cfg.clip_eps, cfg.horizon) == (
        32, 0.01, 0.95, 0.4, 3, 0.99, 1.0, 1e-4, 0.2, 128)
    assert cfg.obs_dim == 67 and cfg.action_dim == 2
    learner = PPOLearner(TINY)
    np.testing.assert_allclose(learner.model.std().detach(), [0.4, 0.4], rtol=1e-6)


@pytest.mark.unit
def test_actions_inside_box_and_mean_deterministic():
    learner = PPOLearner(dataclasses.replace(TINY, initial_std=3.0))
    obs = np.ones(6, np.float32)
    for _ in range(50):
        act = learner.act(obs)
        assert -1.0 <= act.action[0] <= 1.0 and 0.0 <= act.action[1] <= 1.0
    np.testing.assert_array_equal(learner.act(obs, True).action, learner.act(obs, True).action)


@pytest.mark.unit
def test_invalid_config_names_valid_range():
    with pytest.raises(ConfigError, match=r'gamma must be in \[0, 1\]'):
        PPOLearner(dataclasses.replace(TINY, gamma=1.5))


@pytest.mark.unit
def test_same_seed_identical_updates_different_seed_differs():
    runs = []
    for seed in (0, 0, 1):
        learner = PPOLearner(dataclasses.replace(TINY, seed=seed))
        metrics = learner.update(fill(learner))
        runs.append((metrics, [p.detach().clone() for p in learner.model.parameters()]))
    assert runs[0][0] == runs[1][0]
    for a, b in zip(runs[0][1], runs[1][1], strict=True):
        assert torch.equal(a, b)
    assert any(not torch.equal(a, b) for a, b in zip(runs[0][1], runs[2][1], strict=True))


@pytest.mark.unit
def test_update_reports_metrics_and_clears():
    learner = PPOLearner(TINY)
    last = fill(learner)
    assert learner.ready()
    m = learner.update(last)
    for key in ('policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'std',
                'explained_variance'):
        assert np.isfinite(m[key]), key
    # entropy of a 2-D Gaussian with sigma 0.4 ~ 2 * (0.5 log(2 pi e) + log 0.4) at start
    assert m['entropy'] == pytest.approx(2 * (1.4189385 + np.log(0.4)), abs=0.01)
    assert not learner.ready() and len(learner.buffer) == 0 and learner.n_updates == 1


@pytest.mark.unit
def test_explained_variance_hand_cases():
    returns = np.array([1.0, 2.0, 3.0, 6.0])  # mean 3, variance (4 + 1 + 0 + 9) / 4 = 3.5
    assert explained_variance(returns.copy(), returns) == 1.0  # perfect prediction
    assert explained_variance(returns + 10.0, returns) == 1.0  # an offset is not variance
    assert explained_variance(np.full(4, 3.0), returns) == 0.0  # the mean, everywhere
    # residuals [0, -1, 0, 1]: variance 0.5, so 1 - 0.5 / 3.5 = 6 / 7
    assert explained_variance(np.array([1.0, 3.0, 3.0, 5.0]), returns) == pytest.approx(
        6 / 7, rel=1e-12)
    # mirrored about the mean: residuals 2 (R - mean), variance 4 * 3.5, so 1 - 4 = -3
    assert explained_variance(np.array([5.0, 4.0, 3.0, 0.0]), returns) == pytest.approx(
        -3.0, rel=1e-12)
    # constant returns have no variance to explain
    assert np.isnan(explained_variance(np.array([1.0, 2.0, 3.0]), np.full(3, 2.0)))


@pytest.mark.unit
def test_update_without_last_obs_when_open_raises():
    learner = PPOLearner(TINY)
    fill(learner, n=3)
    with pytest.raises(CurlaAgentError, match='last_obs'):
        learner.update()


@pytest.mark.unit
def test_checkpoint_round_trip_every_field(tmp_path):
    a = PPOLearner(TINY)
    a.update(fill(a))
    fill(a, seed=2, n=5)  # n_transitions moves on; the pending rollout is not saved
    path = a.save(tmp_path / 'ck' / 'agent.pt', extra={'episodes': 7})
    assert [p.name for p in path.parent.iterdir()] == ['agent.pt']  # no temp file left
    b = PPOLearner(dataclasses.replace(TINY, seed=99))
    assert b.load(path) == {'episodes': 7}
    assert (b.n_updates, b.n_transitions) == (1, 21)
    for k, v in a.model.state_dict().items():
        assert torch.equal(v, b.model.state_dict()[k]), k
    sa, sb = a.optimizer.state_dict(), b.optimizer.state_dict()
    assert sa['param_groups'] == sb['param_groups']
    for i, st in sa['state'].items():
        for k, v in st.items():
            assert torch.equal(v, sb['state'][i][k]), (i, k)
    assert torch.equal(a.generator.get_state(), b.generator.get_state())
    a.buffer.clear()
    # same state -> same sampled actions and same next update
    obs = np.ones(6, np.float32)
    assert a.act(obs).log_prob == b.act(obs).log_prob
    assert a.update(fill(a, seed=3)) == b.update(fill(b, seed=3))


@pytest.mark.unit
def test_checkpoint_errors(tmp_path):
    with pytest.raises(CheckpointError, match='no checkpoint'):
        PPOLearner(TINY).load(tmp_path / 'missing.pt')
    path = PPOLearner(TINY).save(tmp_path / 'a.pt')
    with pytest.raises(CheckpointError, match='pi_hidden'):
        PPOLearner(dataclasses.replace(TINY, pi_hidden=(9,))).load(path)
    # same shapes, but the mean head means something else under the other distribution
    with pytest.raises(CheckpointError, match='action_distribution=clipped vs squashed'):
        PPOLearner(dataclasses.replace(TINY, action_distribution='squashed')).load(path)
    # a checkpoint from before the field existed is a clipped one
    old = torch.load(path, weights_only=True)
    del old['config']['action_distribution']
    torch.save(old, tmp_path / 'old.pt')
    PPOLearner(TINY).load(tmp_path / 'old.pt')
    with pytest.raises(CheckpointError, match='action_distribution'):
        PPOLearner(dataclasses.replace(TINY, action_distribution='squashed')).load(
            tmp_path / 'old.pt')
    # weights_only refuses arbitrary pickled objects
    torch.save({'format': 'curla_agent.ppo/1', 'x': object()}, tmp_path / 'evil.pt')
    with pytest.raises(CheckpointError, match='cannot read'):
        PPOLearner(TINY).load(tmp_path / 'evil.pt')


@pytest.mark.unit
def test_expected_clipped_action_hand_values():
    import torch

    from curla_agent.ppo.learner import expected_clipped_action

    t = torch.tensor
    # N(0, 1) clipped to [0, 1]: (1 - Phi(1)) + phi(0) - phi(1) = 0.158655 + 0.398942 - 0.241971
    out = expected_clipped_action(t([0.0]), t([1.0]), t([0.0]), t([1.0]))
    assert float(out[0]) == pytest.approx(0.315626, abs=1e-5)
    # Far inside the box with a small std it is the mean; far outside it is the bound.
    out = expected_clipped_action(t([0.3, 5.0]), t([1e-3, 0.1]), t([-1.0, -1.0]), t([1.0, 1.0]))
    assert out.tolist() == pytest.approx([0.3, 1.0], abs=1e-6)
    # Symmetric around the middle of a symmetric box: the middle.
    out = expected_clipped_action(t([0.0]), t([3.0]), t([-1.0]), t([1.0]))
    assert float(out[0]) == pytest.approx(0.0, abs=1e-7)


@pytest.mark.unit
def test_eval_action_is_the_expected_clipped_action_unless_asked_for_the_mean():
    from curla_agent.ppo.learner import expected_clipped_action

    obs = np.ones(6, np.float32)
    learner = PPOLearner(dataclasses.replace(TINY, initial_std=0.4))
    act = learner.act(obs, True)
    std = learner.model.log_std.exp().detach()
    want = expected_clipped_action(torch.from_numpy(act.raw_action), std,
                                   torch.tensor([-1.0, 0.0]), torch.tensor([1.0, 1.0]))
    np.testing.assert_allclose(act.action, want.numpy(), rtol=1e-6)
    assert not np.allclose(act.action, np.clip(act.raw_action, [-1, 0], [1, 1]))
    reference = PPOLearner(dataclasses.replace(TINY, initial_std=0.4,
                                               eval_expected_action=False))
    act = reference.act(obs, True)
    np.testing.assert_array_equal(act.action, np.clip(act.raw_action, [-1, 0], [1, 1]))


@pytest.mark.unit
def test_squashed_policy_maps_samples_through_tanh_and_acts_with_tanh_of_mu():
    squashed = PPOLearner(dataclasses.replace(TINY, initial_std=2.0,
                                              action_distribution='squashed'))
    low, high = np.array([-1.0, 0.0]), np.array([1.0, 1.0])
    obs = np.ones(6, np.float32)
    raws = []
    for _ in range(200):
        act = squashed.act(obs)
        # the env action is the box-mapped tanh of the stored raw sample, never a clip
        want = (low + high) / 2 + (high - low) / 2 * np.tanh(act.raw_action.astype(np.float64))
        np.testing.assert_allclose(act.action, want, rtol=1e-6, atol=1e-6)
        assert np.all(act.action >= low) and np.all(act.action <= high)
        raws.append(act.raw_action)
    raws = np.array(raws)
    assert np.any(np.abs(raws) > 1.0)   # raw samples leave the box; actions never do
    mu = squashed.model.mean(torch.from_numpy(obs)[None])[0].detach().numpy()
    evaluation = squashed.act(obs, True)
    np.testing.assert_array_equal(evaluation.raw_action, mu)
    np.testing.assert_allclose(evaluation.action, (low + high) / 2 + (high - low) / 2
                               * np.tanh(mu.astype(np.float64)), rtol=1e-6, atol=1e-6)
    # tanh(mu) is the median of the sampled actions: half of them lie on each side
    below = (np.tanh(raws) < np.tanh(mu)).mean(axis=0)
    assert np.all(np.abs(below - 0.5) < 0.12)
    # the log-probability stored is the Gaussian one of the raw sample, as PPO's ratio needs
    act = squashed.act(obs)
    std = squashed.model.log_std.exp().detach().numpy()
    z = (act.raw_action - mu) / std
    want = float(np.sum(-0.5 * z * z - np.log(std) - 0.5 * np.log(2 * np.pi)))
    assert act.log_prob == pytest.approx(want, abs=1e-5)
    fill(squashed)                     # the update runs on raw actions, as with clipping
    assert np.isfinite(squashed.update(np.ones(6, np.float32))['policy_loss'])
    with pytest.raises(ConfigError, match="ActionDistribution: unknown value 'gamma'; "
                                          "valid: 'clipped', 'squashed', 'linear', 'beta'"):
        PPOLearner(dataclasses.replace(TINY, action_distribution='gamma'))


@pytest.mark.unit
def test_linear_policy_has_an_unbounded_mean_and_clips_what_the_env_gets():
    cfg = dataclasses.replace(TINY, action_distribution='linear', initial_std=0.5,
                              weight_init='orthogonal')
    linear = PPOLearner(cfg)
    obs = np.ones(6, np.float32)
    x = torch.from_numpy(obs)[None]
    head = linear.model.mean_head(linear.model.pi_body(x))
    mu = linear.model.mean(x)
    torch.testing.assert_close(mu, head)            # no tanh mapping: the head is the mean
    for _ in range(50):
        act = linear.act(obs)
        np.testing.assert_array_equal(act.action, np.clip(act.raw_action, [-1, 0], [1, 1]))
    # clip(mean) and E[clip(a)] as for the clipped distribution, from the unbounded mean
    mean = mu[0].detach()
    greedy = linear.act(obs, True, expected=False)
    np.testing.assert_array_equal(greedy.action, np.clip(mean.numpy(), [-1, 0], [1, 1]))
    expected = linear.act(obs, True, expected=True)
    want = expected_clipped_action(mean, torch.full((2,), 0.5), torch.tensor([-1.0, 0.0]),
                                   torch.tensor([1.0, 1.0]))
    np.testing.assert_allclose(expected.action, want.numpy(), rtol=1e-6)
    fill(linear)
    assert np.isfinite(linear.update(np.ones(6, np.float32))['policy_loss'])


@pytest.mark.unit
def test_orthogonal_init_has_sb3_gains_and_a_mean_near_zero():
    model = PPOLearner(dataclasses.replace(TINY, weight_init='orthogonal',
                                           pi_hidden=(8, 6))).model
    w0 = model.pi_body[0].weight.detach()               # 8 x 6: orthonormal columns * gain
    torch.testing.assert_close(w0.T @ w0, 2.0 * torch.eye(6), atol=1e-5, rtol=0)
    head = model.mean_head.weight.detach()              # 2 x 6: orthonormal rows * 0.01
    torch.testing.assert_close(head @ head.T, 1e-4 * torch.eye(2), atol=1e-9, rtol=0)
    value = model.value_head.weight.detach()            # 1 x 8, gain 1: unit norm
    assert float(value.norm()) == pytest.approx(1.0, abs=1e-6)
    assert all(float(m.bias.abs().max()) == 0.0 for m in model.modules()
               if isinstance(m, torch.nn.Linear))
    with pytest.raises(ConfigError, match="WeightInit: unknown value 'he'; "
                                          "valid: 'reference', 'orthogonal'"):
        PPOLearner(dataclasses.replace(TINY, weight_init='he'))


@pytest.mark.unit
def test_checkpoint_with_one_flat_adam_state_loads_per_parameter(tmp_path):
    a = PPOLearner(TINY)
    a.update(fill(a))
    state = a.state_dict()
    per_param = state['optimizer']['state']
    # the layout of the hand-written update: one flat parameter, one Adam entry
    flat = {'step': per_param[0]['step'].clone()}
    for key in ('exp_avg', 'exp_avg_sq'):
        flat[key] = torch.cat([per_param[i][key].reshape(-1) for i in sorted(per_param)])
    group = {**state['optimizer']['param_groups'][0], 'params': [0]}
    state['optimizer'] = {'state': {0: flat}, 'param_groups': [group]}
    torch.save(state, tmp_path / 'old.pt')
    b = PPOLearner(dataclasses.replace(TINY, seed=5))
    b.load(tmp_path / 'old.pt')
    loaded = b.optimizer.state_dict()['state']
    for i in per_param:
        for key in ('exp_avg', 'exp_avg_sq', 'step'):
            assert torch.equal(loaded[i][key], per_param[i][key]), (i, key)
    assert a.update(fill(a, seed=3)) == b.update(fill(b, seed=3))


@pytest.mark.unit
@pytest.mark.parametrize('norm, invariant', [('minibatch', True), ('rollout', True),
                                             ('none', False)])
def test_advantage_normalisation_makes_updates_affine_invariant(norm, invariant):
    from curla_agent.ppo.update import Rollout, ppo_update

    cfg = dataclasses.replace(TINY, advantage_norm=norm, lr=1e-2)
    g = torch.Generator().manual_seed(0)
    n = cfg.horizon
    base = dict(obs=torch.randn(n, cfg.obs_dim, generator=g),
                actions=torch.randn(n, 2, generator=g),
                log_probs=torch.randn(n, generator=g) - 2.0,
                returns=torch.randn(n, generator=g))
    adv = torch.randn(n, generator=g)
    weights = []
    for advantages in (adv, 3.0 * adv + 5.0):
        learner = PPOLearner(cfg)
        ppo_update(learner.model, learner.optimizer, Rollout(advantages=advantages, **base),
                   cfg, torch.Generator().manual_seed(1))
        weights.append(torch.cat([p.detach().reshape(-1) for p in learner.model.parameters()]))
    same = torch.allclose(weights[0], weights[1], rtol=1e-4, atol=1e-6)
    assert same is invariant


@pytest.mark.unit
def test_bound_loss_brings_a_linear_mean_back_into_the_box():
    # A throttle mean far below the box: every sample clips to 0, so no reward can depend
    # on it and only noise moves it, both ways; the bound term pulls it up. Same seed, same
    # rewards, with and without the term.
    def run(coef):
        cfg = dataclasses.replace(TINY, action_distribution='linear', weight_init='orthogonal',
                                  bound_coef=coef, lr=1e-2)
        learner = PPOLearner(cfg)
        with torch.no_grad():
            learner.model.mean_head.bias[1] = -3.0
        obs = np.ones(6, np.float32)
        for _ in range(5):
            for t in range(cfg.horizon):
                act = learner.act(obs)
                assert act.action[1] == 0.0
                learner.add(obs, act.raw_action, act.log_prob, act.value, 1.0 + 0.1 * t,
                            done=False)
            learner.update(obs)
        return float(learner.model.mean(torch.from_numpy(obs)[None])[0, 1])

    free, bounded = run(0.0), run(0.1)
    assert free < -2.0 and bounded > free + 0.5, (free, bounded)


@pytest.mark.unit
def test_bound_coef_needs_the_linear_mean():
    with pytest.raises(ConfigError, match='linear mean only'):
        dataclasses.replace(TINY, bound_coef=0.1)
    with pytest.raises(ConfigError, match='bound_coef must be >= 0'):
        dataclasses.replace(TINY, action_distribution='linear', bound_coef=-1.0)


@pytest.mark.unit
def test_annealed_learning_rate_falls_linearly_to_zero_and_stays():
    from curla_agent.ppo.learner import learning_rate

    cfg = dataclasses.replace(TINY, lr=1e-3, lr_anneal_steps=64)
    assert [learning_rate(cfg, n) for n in (0, 16, 48, 64, 100)] == pytest.approx(
        [1e-3, 7.5e-4, 2.5e-4, 0.0, 0.0])
    assert learning_rate(TINY, 10**6) == TINY.lr            # 0 = constant (Table 2)
    # The update runs at the rate of the transitions seen so far: after 64 the weights stay.
    learner = PPOLearner(cfg)
    rates = []
    for _ in range(5):
        last = fill(learner)
        before = [p.detach().clone() for p in learner.model.parameters()]
        learner.update(last)
        rates.append(learner.optimizer.param_groups[0]['lr'])
        moved = any(not torch.equal(a, b) for a, b in
                    zip(before, learner.model.parameters(), strict=True))
        assert moved == (rates[-1] > 0), rates
    assert rates == pytest.approx([7.5e-4, 5e-4, 2.5e-4, 0.0, 0.0])
    with pytest.raises(ConfigError, match='lr_anneal_steps must be >= 0'):
        dataclasses.replace(TINY, lr_anneal_steps=-1)


@pytest.mark.unit
def test_eval_ema_averages_the_weights_evaluation_acts_with(tmp_path):
    from curla_agent.online import AgentMode, OnlineAgent, OnlineConfig, read_policy

    cfg = dataclasses.replace(TINY, eval_ema=0.75)
    trained = OnlineAgent(cfg, OnlineConfig(measurement_scale=(1.0, 1.0)))
    learner = trained.learner
    plain = PPOLearner(TINY)  # the same seed: the same start and the same first update
    start = {k: v.clone() for k, v in learner.model.state_dict().items()}
    assert all(torch.equal(v, learner.eval_model.state_dict()[k]) for k, v in start.items())
    assert plain.eval_model is None
    learner.update(fill(learner))
    plain.update(fill(plain))
    after1 = {k: v.clone() for k, v in learner.model.state_dict().items()}
    assert all(torch.equal(v, plain.model.state_dict()[k]) for k, v in after1.items())
    learner.update(fill(learner, seed=2))
    after2 = learner.model.state_dict()
    # two steps by hand: 0.75 (0.75 start + 0.25 after1) + 0.25 after2
    for name, avg in learner.eval_model.state_dict().items():
        want = 0.75 * (0.75 * start[name] + 0.25 * after1[name]) + 0.25 * after2[name]
        torch.testing.assert_close(avg, want, rtol=1e-6, atol=1e-7)
    obs = np.linspace(-1, 1, cfg.obs_dim).astype(np.float32)
    ema_act = learner.act(obs, deterministic=True).action
    learned = learner.act(obs, deterministic=True, model=learner.model).action
    assert not np.allclose(ema_act, learned)  # evaluation acts with the average
    assert np.array_equal(learner.act(obs, deterministic=True,
                                      model=learner.snapshot()).action, ema_act)
    # A checkpoint keeps both; its policy part (curla eval, export) is the average.
    path = trained.save(tmp_path / 'agent.pt')
    again = PPOLearner(cfg)
    again.load(path)
    assert np.array_equal(again.act(obs, deterministic=True).action, ema_act)
    assert all(torch.equal(v, after2[k]) for k, v in again.model.state_dict().items())
    policy = read_policy(path)
    assert all(torch.equal(v, learner.eval_model.state_dict()[k])
               for k, v in policy['model'].items())
    agent = OnlineAgent.from_file(path, AgentMode.EVAL)
    assert agent.learner.eval_model is None
    assert np.array_equal(agent.learner.act(obs, deterministic=True).action, ema_act)
    with pytest.raises(ConfigError, match='eval_ema must be in'):
        dataclasses.replace(TINY, eval_ema=1.0)


@pytest.mark.unit
def test_anchor_term_is_the_gaussian_kl_to_the_anchor_policy():
    # Two Gaussians with one sigma whose means differ by d in one component: KL = d^2/2s^2.
    cfg = dataclasses.replace(TINY, action_distribution='linear', anchor_coef=0.5)
    learner = PPOLearner(cfg)
    learner.set_anchor()
    with torch.no_grad():
        learner.model.mean_head.bias[1] += 0.3
    obs = torch.randn(5, cfg.obs_dim, generator=torch.Generator().manual_seed(0))
    args = (torch.zeros(5, 2), torch.zeros(5), torch.ones(5), torch.zeros(5))
    loss, terms = ppo_loss(learner.model, obs, *args, cfg, learner.anchor_model)
    plain, plain_terms = ppo_loss(learner.model, obs, *args, cfg)
    sigma = float(learner.model.std()[1])
    want = 0.3 ** 2 / (2 * sigma ** 2)
    assert float(terms['anchor_kl']) == pytest.approx(want, rel=1e-4)
    assert float(loss - plain) == pytest.approx(0.5 * want, rel=1e-4)
    assert 'anchor_kl' not in plain_terms
    assert float(ppo_loss(learner.model, obs, *args, dataclasses.replace(cfg, anchor_coef=0.0),
                          learner.anchor_model)[0]) == pytest.approx(float(plain))


@pytest.mark.unit
def test_the_anchor_is_the_evaluated_policy_at_the_switch_and_holds_it_back(tmp_path):
    from curla_agent.online import OnlineAgent, OnlineConfig

    base = dataclasses.replace(TINY, action_distribution='linear', weight_init='orthogonal',
                               eval_ema=0.5, lr=1e-2)
    stage1 = PPOLearner(base)
    assert stage1.anchor_model is None
    obs = np.ones(base.obs_dim, np.float32)
    train_throttle_bandit(stage1, obs, target=0.2, updates=3)
    path = stage1.save(tmp_path / 'stage1.pt')
    mean = lambda model: float(model.mean(torch.from_numpy(obs)[None])[0, 1])  # noqa: E731
    start = mean(stage1.eval_model)

    def stage2(coef):
        agent = OnlineAgent(dataclasses.replace(base, anchor_coef=coef),
                            OnlineConfig(measurement_scale=(1.0, 1.0)))
        agent.load(path)
        assert not agent.set_stage(1) and agent.learner.anchor_model is None
        assert agent.set_stage(2) == (coef > 0) and not agent.set_stage(2)  # once
        train_throttle_bandit(agent.learner, obs, target=0.9, updates=6)
        return agent.learner

    free, anchored = stage2(0.0), stage2(20.0)
    assert free.anchor_model is None
    # the anchor is the checkpoint's evaluated policy (the average), and stays it
    assert mean(anchored.anchor_model) == pytest.approx(start)
    moved_free, moved_anchored = mean(free.model) - start, mean(anchored.model) - start
    assert moved_free > 0.2 and moved_anchored < 0.5 * moved_free, (moved_free, moved_anchored)
    # a checkpoint with an anchor restores it, not the policy it was saved with, and the
    # stage it resumes in keeps it
    again = OnlineAgent(anchored.config, OnlineConfig(measurement_scale=(1.0, 1.0)))
    again.load(anchored.save(tmp_path / 'stage2.pt'))
    assert not again.set_stage(2)
    again = again.learner
    assert mean(again.anchor_model) == pytest.approx(start)
    assert mean(again.model) == pytest.approx(mean(anchored.model))
    with pytest.raises(ConfigError, match='anchor_coef must be >= 0'):
        dataclasses.replace(TINY, anchor_coef=-1.0)


@pytest.mark.unit
def test_a_brake_added_to_a_trained_policy_changes_nothing_else(tmp_path):
    from curla_sim.types import Control

    two = dataclasses.replace(TINY, action_distribution='linear', weight_init='orthogonal',
                              eval_ema=0.5, lr=1e-2)
    trained = PPOLearner(two)
    obs = np.linspace(-1, 1, two.obs_dim).astype(np.float32)
    train_throttle_bandit(trained, obs, target=0.6, updates=2)
    path = trained.save(tmp_path / 'two.pt')
    three = dataclasses.replace(two, action_low=(-1.0, 0.0, -1.0), action_high=(1.0, 1.0, 1.0),
                                anchor_coef=1.0)
    braked = PPOLearner(three)
    braked.load(path)
    braked.set_anchor()  # as the switch does (OnlineAgent.set_stage)
    x = torch.from_numpy(np.stack([obs, -obs, 0.5 * obs]))
    for old, new in ((trained.model, braked.model), (trained.eval_model, braked.eval_model)):
        torch.testing.assert_close(new.mean(x)[:, :2], old.mean(x), rtol=0, atol=0)
        torch.testing.assert_close(new.mean(x)[:, 2], torch.full((3,), -1.0))  # the box's edge
        torch.testing.assert_close(new.value(x), old.value(x), rtol=0, atol=0)
    assert float(braked.model.std()[2]) == pytest.approx(three.initial_std)
    # evaluation brakes as much as the samples do on average: E[max(a, 0)] for a mean at -1
    # and sigma 0.4, sigma phi(2.5) - 1 (1 - Phi(2.5)) = 0.0008 (steer, throttle as before)
    act = braked.act(obs, deterministic=True)
    want = trained.act(obs, deterministic=True).action
    np.testing.assert_allclose(act.action[:2], want, rtol=1e-6)
    assert act.action[2] == pytest.approx(0.4 * 0.017528 - 0.0062097, abs=2e-5)
    assert Control.from_action(act.action).brake == pytest.approx(float(act.action[2]))
    assert Control.acting_low((-1.0, -0.25, -0.5)) == (-1.0, -0.25, 0.0)
    assert Control.from_action([0.0, 0.4, 0.3]) == Control(0.0, 0.4, 0.3)
    # the anchor (the averaged policy) holds steer and throttle: moving the brake's mean
    # leaves its term as it was, moving the throttle's does not
    assert braked.anchor_actions == 2
    args = (torch.zeros(3, 3), torch.zeros(3), torch.ones(3), torch.zeros(3))

    def anchor_kl():
        _, terms = ppo_loss(braked.model, x, *args, three, braked.anchor_model,
                            braked.anchor_actions)
        return float(terms['anchor_kl'])

    start = anchor_kl()
    with torch.no_grad():
        braked.model.mean_head.bias[2] += 0.7
    assert anchor_kl() == pytest.approx(start, rel=1e-6)
    with torch.no_grad():
        braked.model.mean_head.bias[1] += 0.5
    assert anchor_kl() > start + 0.1
    # it learns and round-trips: the brake learns, the anchor and its width are kept
    before = float(braked.model.mean_head.bias[2])
    for _ in range(2):
        last = fill(braked)
        braked.update(last)
    assert float(braked.model.mean_head.bias[2]) != before
    again = PPOLearner(three)
    again.load(braked.save(tmp_path / 'three.pt'))
    assert again.anchor_actions == 2
    torch.testing.assert_close(again.anchor_model.mean(x), braked.anchor_model.mean(x))
