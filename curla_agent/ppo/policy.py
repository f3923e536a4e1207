"""Gaussian policy and value function: two separate ReLU MLPs (reference: Vergara 2019)."""

import math

import torch
from torch import nn

from curla_agent.ppo.config import ActionDistribution, PPOConfig, WeightInit

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def _mlp(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in hidden:
        layers += [nn.Linear(in_dim, size), nn.ReLU()]
        in_dim = size
    return nn.Sequential(*layers)


class ActorCritic(nn.Module):
    """pi(a|s) = N(mean(s), diag(exp(log_std))^2) and V(s), with no shared layers.

    Clipped (the reference): mean(s) = low + (tanh(W h_pi(s) + b) + 1) / 2 * (high - low)
    lies inside the action box and the env gets clip(a). Squashed (an option): mean(s) =
    W h_pi(s) + b and the env gets low + (tanh(a) + 1) / 2 * (high - low). Linear (SB3's):
    mean(s) = W h_pi(s) + b and the env gets clip(a). log_std is one
    learnable vector that does not depend on the state, starting at log(initial_std).
    """

    def __init__(self, config: PPOConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.pi_body = _mlp(config.obs_dim, config.pi_hidden)
        self.mean_head = nn.Linear(config.pi_hidden[-1], config.action_dim)
        self.vf_body = _mlp(config.obs_dim, config.vf_hidden)
        self.value_head = nn.Linear(config.vf_hidden[-1], 1)
        self.log_std = nn.Parameter(
            torch.full((config.action_dim,), math.log(config.initial_std))
        )
        low = torch.tensor(config.action_low, dtype=torch.float32)
        high = torch.tensor(config.action_high, dtype=torch.float32)
        # low + (t + 1) / 2 * (high - low) == center + half_range * t: one fused op.
        self.register_buffer('action_center', (high + low) / 2)
        self.register_buffer('action_half_range', (high - low) / 2)
        self.squashed = config.action_distribution is ActionDistribution.SQUASHED
        self.bounded_mean = config.action_distribution is ActionDistribution.CLIPPED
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

    def mean(self, obs: torch.Tensor) -> torch.Tensor:
        """Mean of the Gaussian over raw actions (the deterministic action's source).

        Clipped: the tanh-scaled head output, in [low, high]. Squashed and linear: the head
        output itself (unbounded; before tanh when squashed).
        """
        head = self.mean_head(self.pi_body(obs))
        return self.to_box(head) if self.bounded_mean else head

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.value_head(self.vf_body(obs)).squeeze(-1)

    def std(self) -> torch.Tensor:
        """Per-action standard deviation exp(log_std)."""
        return self.log_std.exp()

    def distribution(self, obs: torch.Tensor) -> torch.distributions.Normal:
        """pi(. | obs) over raw actions: N(mean(obs), std), one factor per action."""
        mean = self.mean(obs)
        return torch.distributions.Normal(mean, self.std().expand_as(mean))
