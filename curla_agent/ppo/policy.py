"""Gaussian policy and value function: two separate ReLU MLPs (reference: Vergara 2019)."""

import math

import torch
from torch import nn

from curla_agent.ppo.config import PPOConfig

HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
HALF_LOG_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def _mlp(in_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for size in hidden:
        layers += [nn.Linear(in_dim, size), nn.ReLU()]
        in_dim = size
    return nn.Sequential(*layers)


@torch.no_grad()
def mlp_forward(layers: list[nn.Linear], x: torch.Tensor) -> list[torch.Tensor]:
    """Run Linear-ReLU-...-Linear without autograd; return [x, h_1, ..., output]."""
    acts = [x]
    last = len(layers) - 1
    for i, layer in enumerate(layers):
        h = torch.addmm(layer.bias, acts[-1], layer.weight.t())
        if i < last:
            h.relu_()
        acts.append(h)
    return acts


@torch.no_grad()
def mlp_backward(layers: list[nn.Linear], acts: list[torch.Tensor],
                 grad_out: torch.Tensor) -> None:
    """Backpropagate d loss / d output (`grad_out`) through an `mlp_forward` stack.

    Each layer's weight and bias gradient is written into the existing `.grad` tensors
    (allocated when missing); the input gets no gradient.
    """
    grad = grad_out
    for i in range(len(layers) - 1, -1, -1):
        weight, bias = layers[i].weight, layers[i].bias
        if weight.grad is None or bias.grad is None:
            weight.grad, bias.grad = torch.empty_like(weight), torch.empty_like(bias)
        torch.mm(grad.t(), acts[i], out=weight.grad)
        torch.sum(grad, 0, out=bias.grad)
        if i > 0:  # through the ReLU that produced acts[i]
            grad = torch.ops.aten.threshold_backward(grad.mm(weight), acts[i], 0.0)


def flatten_parameters(module: nn.Module) -> nn.Parameter:
    """Put all of `module`'s parameters into one buffer and their gradients into another.

    Returns the buffer as a Parameter (with `.grad` set); the module's parameters and their
    `.grad` become views of the two, so `state_dict` and `load_state_dict` work as before
    (in place) and one optimizer over the returned Parameter updates them all. Fused Adam
    then steps one 370k-element tensor: 0.67 ms against 0.87 ms for the 13 separate ones.
    The gradients must be written in place from then on (never `zero_grad(set_to_none)`).
    """
    params = list(module.parameters())
    flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for p in params]))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    for p in params:
        size = p.numel()
        p.data = flat.data[offset:offset + size].view_as(p)
        p.grad = flat.grad[offset:offset + size].view_as(p)
        offset += size
    return flat


class ActorCritic(nn.Module):
    """pi(a|s) = N(mean(s), diag(exp(log_std))^2) and V(s), with no shared layers.

    Clipped (the reference): mean(s) = low + (tanh(W h_pi(s) + b) + 1) / 2 * (high - low)
    lies inside the action box and the env gets clip(a). Squashed (an option): mean(s) =
    W h_pi(s) + b and the env gets low + (tanh(a) + 1) / 2 * (high - low). log_std is one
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
        self.squashed = config.action_distribution == 'squashed'
        self._init_weights(config, generator)
        # The Linear layers of each network in order, for the update's manual backward.
        self.pi_layers = [m for m in self.pi_body if isinstance(m, nn.Linear)] + [self.mean_head]
        self.vf_layers = [m for m in self.vf_body if isinstance(m, nn.Linear)] + [self.value_head]

    def _init_weights(self, config: PPOConfig, generator: torch.Generator | None) -> None:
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

        Clipped: the tanh-scaled head output, in [low, high]. Squashed: the head output
        itself (unbounded, before tanh).
        """
        head = self.mean_head(self.pi_body(obs))
        return head if self.squashed else self.to_box(head)

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s), shape (batch,)."""
        return self.value_head(self.vf_body(obs)).squeeze(-1)

    def std(self) -> torch.Tensor:
        """Per-action standard deviation exp(log_std)."""
        return self.log_std.exp()

    def pi_forward(self, obs: torch.Tensor) -> list[torch.Tensor]:
        """The policy network's activations for the update, without autograd.

        The last one is the mean-head output, before the box mapping; see `mlp_backward`.
        """
        return mlp_forward(self.pi_layers, obs)

    def vf_forward(self, obs: torch.Tensor) -> list[torch.Tensor]:
        """The value network's activations for the update, ending with V(s) as (batch, 1)."""
        return mlp_forward(self.vf_layers, obs)
