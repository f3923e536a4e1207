"""Gaussian or Beta policy and value function: two separate ReLU MLPs (Vergara 2019)."""

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from curla_agent.errors import CurlaAgentError
from curla_agent.ppo.config import ActionDistribution, PPOConfig, WeightInit

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)
SDE_VAR_EPS = 1e-6
"""Added to gSDE's variance h^2 @ sigma^2 before the square root (SB3's epsilon), so a
state whose hidden layer is all zeros still has a density."""
BETA_EPS = 1e-6
"""A Beta sample is clamped to [BETA_EPS, 1 - BETA_EPS] before it is stored, so its
log-density stays finite (at x = 0 and alpha = 1 its term (alpha - 1) log x is 0 * -inf)."""


def _mlp(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in hidden:
        layers += [nn.Linear(in_dim, size), nn.ReLU()]
        in_dim = size
    return nn.Sequential(*layers)


def sample_gamma(concentration, generator: torch.Generator,
                 candidates: int = 4) -> np.ndarray:
    """Gamma(k, 1) samples (float64), one per k of the 1-D `concentration` (every k >= 1).

    Marsaglia and Tsang 2000 ("A simple method for generating gamma variables"): with
    d = k - 1/3, c = 1 / sqrt(9 d), z ~ N(0, 1), u ~ U(0, 1) and v = (1 + c z)^3, accept
    d v when v > 0 and log u < z^2 / 2 + d - d v + d log v. The draws come from `generator`
    alone (torch's Gamma.sample has no generator argument), so a seeded generator gives the
    same samples and a restored generator state continues the stream. Each k tries
    `candidates` proposals from one normal and one uniform draw (each accepted with
    probability >= 0.95 for k >= 1); the rare k with none accepted draws again. Plain
    Python floats do the arithmetic: for the four values of one act call, torch's or
    numpy's per-operation overhead costs several times more.
    """
    ks = [float(k) for k in np.asarray(concentration, np.float64).reshape(-1)]
    shape = (candidates, len(ks))
    z = torch.randn(shape, generator=generator, dtype=torch.float64).tolist()
    u = torch.rand(shape, generator=generator, dtype=torch.float64).tolist()
    out = np.empty(len(ks))
    again = []
    for i, k in enumerate(ks):
        d = k - 1.0 / 3.0
        c = 1.0 / math.sqrt(9.0 * d)
        for z_j, u_j in zip(z, u, strict=True):
            v = 1.0 + c * z_j[i]
            if v <= 0.0:
                continue
            v = v * v * v
            # 1 - u is U(0, 1] as well, and its log is never -inf
            if math.log1p(-u_j[i]) < 0.5 * z_j[i] * z_j[i] + d - d * v + d * math.log(v):
                out[i] = d * v
                break
        else:
            again.append(i)
    if again:
        out[again] = sample_gamma([ks[i] for i in again], generator, candidates)
    return out


def sample_beta(alpha, beta, generator: torch.Generator) -> np.ndarray:
    """Beta(alpha, beta) samples (float64) as G_a / (G_a + G_b); 1-D alpha, beta >= 1."""
    alpha = np.asarray(alpha, np.float64).reshape(-1)
    gammas = sample_gamma(np.concatenate([alpha, np.asarray(beta, np.float64).reshape(-1)]),
                          generator)
    g_alpha, g_beta = gammas[:len(alpha)], gammas[len(alpha):]
    return g_alpha / (g_alpha + g_beta)


class ActorCritic(nn.Module):
    """pi(a|s), a Gaussian or a Beta per action, and V(s), with no shared layers.

    Gaussian (clipped, squashed, linear): pi = N(mean(s), diag(exp(log_std))^2) over raw
    actions. Clipped (the reference): mean(s) = low + (tanh(W h_pi(s) + b) + 1) / 2 *
    (high - low) lies inside the action box and the env gets clip(a). Squashed (an option):
    mean(s) = W h_pi(s) + b and the env gets low + (tanh(a) + 1) / 2 * (high - low). Linear
    (SB3's): mean(s) = W h_pi(s) + b and the env gets clip(a). log_std is one learnable
    vector that does not depend on the state, starting at log(initial_std).

    Beta (Chou et al. 2017, an option): raw actions x ~ Beta(alpha(s), beta(s)) on (0, 1),
    one factor per action, and the env gets low + x * (high - low). `mean_head` then has
    2 * action_dim outputs (h_alpha, h_beta), alpha = 1 + softplus(h_alpha) and beta =
    1 + softplus(h_beta), so every density is unimodal inside the box and a head near zero
    starts at alpha = beta = 1 + ln 2 (the middle of the box). There is no log_std: the
    spread depends on the state through alpha and beta (`log_std` is None).

    gSDE (`sde_sample_freq` > 0, the Gaussians only): log_std is a (hidden, action_dim)
    matrix and the std of action j in state s is sqrt(sum_i h_i(s)^2 sigma_ij^2 + eps),
    h(s) the last hidden layer of the policy body, detached (`sde_std`); the learner
    draws the noise matrix itself (`PPOLearner.act`).
    """

    def __init__(self, config: PPOConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.beta = config.action_distribution is ActionDistribution.BETA
        self.squashed = config.action_distribution is ActionDistribution.SQUASHED
        self.sde = config.sde
        self.bounded_mean = config.action_distribution is ActionDistribution.CLIPPED
        self.pi_body = _mlp(config.obs_dim, config.pi_hidden)
        head_size = 2 * config.action_dim if self.beta else config.action_dim
        self.mean_head = nn.Linear(config.pi_hidden[-1], head_size)
        self.vf_body = _mlp(config.obs_dim, config.vf_hidden)
        self.value_head = nn.Linear(config.vf_hidden[-1], 1)
        if self.beta:
            self.register_parameter('log_std', None)
        else:
            shape = ((config.pi_hidden[-1], config.action_dim) if self.sde
                     else (config.action_dim,))
            self.log_std = nn.Parameter(torch.full(shape, math.log(config.initial_std)))
        low = torch.tensor(config.action_low, dtype=torch.float32)
        high = torch.tensor(config.action_high, dtype=torch.float32)
        # low + (t + 1) / 2 * (high - low) == center + half_range * t: one fused op.
        self.register_buffer('action_center', (high + low) / 2)
        self.register_buffer('action_half_range', (high - low) / 2)
        # Not persistent: checkpoints and policy files written before the Beta keep loading.
        self.register_buffer('action_low', low, persistent=False)
        self.register_buffer('action_width', high - low, persistent=False)
        self._init_weights(config, generator)

    def _init_weights(self, config: PPOConfig, generator: torch.Generator | None) -> None:
        if config.weight_init is WeightInit.ORTHOGONAL:
            # SB3's ActorCriticPolicy (ortho_init=True) and CleanRL's layer_init: the policy
            # starts with a near-zero mean, so exploration comes from sigma alone.
            for module in self.modules():
                if isinstance(module, nn.Linear):
                    nn.init.orthogonal_(module.weight, math.sqrt(2.0), generator=generator)
                    nn.init.zeros_(module.bias)
            nn.init.orthogonal_(self.mean_head.weight, 0.01, generator=generator)
            nn.init.orthogonal_(self.value_head.weight, 1.0, generator=generator)
            return
        # As the reference (TF1 defaults): Glorot-uniform layers with zero bias, and a
        # mean layer drawn with variance mean_init_scale / fan_in so the initial mean sits
        # near the middle of the box and exploration comes from sigma.
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight, generator=generator)
                nn.init.zeros_(module.bias)
        fan_in = self.mean_head.in_features
        nn.init.normal_(
            self.mean_head.weight, std=math.sqrt(config.mean_init_scale / fan_in),
            generator=generator,
        )

    def to_box(self, u: torch.Tensor) -> torch.Tensor:
        """Map onto [low, high] through tanh: center + half_range * tanh(u)."""
        return torch.addcmul(self.action_center, self.action_half_range, torch.tanh(u))

    def from_unit(self, x: torch.Tensor) -> torch.Tensor:
        """Map [0, 1] onto [low, high] linearly: low + x * (high - low) (the Beta's)."""
        return torch.addcmul(self.action_low, self.action_width, x)

    def concentrations(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(alpha, beta) of the Beta policy, each (batch, action_dim) and >= 1."""
        alpha_beta = 1.0 + functional.softplus(self.mean_head(self.pi_body(obs)))
        alpha, beta = alpha_beta.chunk(2, -1)
        return alpha, beta

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean of the distribution over raw actions (the deterministic action's source).

        Clipped: the tanh-scaled head output, in [low, high]. Squashed and linear: the head
        output itself (unbounded; before tanh when squashed). Beta: alpha / (alpha + beta),
        in (0, 1).
        """
        if self.beta:
            alpha, beta = self.concentrations(obs)
            return alpha / (alpha + beta)
        return self.mean_of(self.pi_body(obs))

    def mean_of(self, hidden: torch.Tensor) -> torch.Tensor:
        """The Gaussian mean from the policy body's last hidden layer `hidden`."""
        head = self.mean_head(hidden)
        return self.to_box(head) if self.bounded_mean else head

    def sde_std(self, hidden: torch.Tensor) -> torch.Tensor:
        """The std per action under gSDE, sqrt(h^2 @ sigma^2 + eps), from the last hidden layer.

        No gradient reaches the hidden layer through it (SB3's learn_features=False): the
        spread learns through sigma alone and the hidden layer through the mean.
        """
        variance = (hidden.detach() ** 2) @ (2.0 * self.log_std).exp()
        return torch.sqrt(variance + SDE_VAR_EPS)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.value_head(self.vf_body(obs)).squeeze(-1)

    def std(self, obs: torch.Tensor | None = None) -> torch.Tensor:
        """Per-action standard deviation of the policy.

        Gaussian: exp(log_std) over raw actions, shape (action_dim,), the same in every
        state (`obs` is not needed). gSDE: `sde_std` in each state of `obs`. Beta: the
        standard deviation of the env's action low + x * (high - low) in each state of
        `obs`. The state-dependent ones have shape (batch, action_dim).
        """
        if not (self.beta or self.sde):
            return self.log_std.exp()
        if obs is None:
            raise CurlaAgentError("this policy's std depends on the state (Beta or gSDE), "
                                  'so std() needs the observations')
        if self.sde:
            return self.sde_std(self.pi_body(obs))
        return self.distribution(obs).stddev * self.action_width

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Distribution:
        """pi(. | obs) over raw actions, one factor per action.

        N(mean(obs), std) for the Gaussians; Beta(alpha(obs), beta(obs)) over (0, 1).
        """
        if self.beta:
            return torch.distributions.Beta(*self.concentrations(obs))
        if self.sde:
            hidden = self.pi_body(obs)
            return torch.distributions.Normal(self.mean_of(hidden), self.sde_std(hidden))
        mean = self.mean(obs)
        return torch.distributions.Normal(mean, self.std().expand_as(mean))
