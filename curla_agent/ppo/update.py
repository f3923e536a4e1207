"""One PPO-Clip update over a rollout (Schulman et al. 2017; paper eqs 10-11).

The loss reads top to bottom with named intermediates and autograd differentiates it
(CleanRL's `ppo_continuous_action.py` is the model), so a change to the distribution or
the loss is a change here and nowhere else. On the project's 2-core CPU one Table 2
update takes a few tens of ms (`curla agent bench`), against about a second and a half
for the 128 lockstep steps it learns from.
"""

from typing import NamedTuple

import numpy as np
import torch

from curla_agent.ppo.config import AdvantageNorm, PPOConfig
from curla_agent.ppo.policy import ActorCritic

LOSS_TERMS = ('policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'loss')
"""The per-minibatch figures `ppo_loss` returns, averaged by `ppo_update` (and
'anchor_kl' with an anchor policy)."""


class Rollout(NamedTuple):
    """One rollout with its GAE advantages and returns (float32 tensors)."""

    obs: torch.Tensor
    actions: torch.Tensor
    """The raw samples the log-probs refer to: Gaussian ones before clipping or tanh, or
    Beta ones in (0, 1) before the map onto the box."""
    log_probs: torch.Tensor
    advantages: torch.Tensor
    returns: torch.Tensor


def clipped_surrogate(ratio: torch.Tensor, advantages: torch.Tensor,
                      clip_eps: float) -> torch.Tensor:
    """The negated clipped objective of eq 11: mean(max(-A r, -A clip(r, 1-eps, 1+eps)))."""
    pg_loss1 = -advantages * ratio
    pg_loss2 = -advantages * torch.clamp(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    return torch.max(pg_loss1, pg_loss2).mean()


def ppo_loss(model: ActorCritic, obs: torch.Tensor, actions: torch.Tensor,
             old_log_probs: torch.Tensor, advantages: torch.Tensor, returns: torch.Tensor,
             config: PPOConfig, anchor: ActorCritic | None = None,
             anchor_actions: int | None = None
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """The PPO loss of one minibatch (to backpropagate) and its named terms.

    loss = L_clip + c_v * mean((V - R)^2) - c_e * H, with the distribution over raw
    actions of `model.distribution`: a Gaussian (its entropy does not depend on the state:
    sum log sigma + c) or a Beta (torch's log-prob and entropy, both state-dependent).
    With an `anchor` policy and `anchor_coef` > 0, plus anchor_coef * mean KL(anchor || pi)
    over the first `anchor_actions` action components (default all).
    """
    dist = model.distribution(obs)
    new_log_probs = dist.log_prob(actions).sum(-1)
    log_ratio = new_log_probs - old_log_probs
    ratio = log_ratio.exp()
    policy_loss = clipped_surrogate(ratio, advantages, config.clip_eps)
    value_loss = ((model.value(obs) - returns) ** 2).mean()
    entropy = dist.entropy().sum(-1).mean()
    loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
    if config.bound_coef > 0.0:
        # the linear mean beyond the box: squared distance past each bound, per component
        below = torch.clamp(model.action_center - model.action_half_range - dist.mean, min=0.0)
        above = torch.clamp(dist.mean - model.action_center - model.action_half_range, min=0.0)
        loss = loss + config.bound_coef * (below ** 2 + above ** 2).sum(-1).mean()
    terms = {}
    if anchor is not None and config.anchor_coef > 0.0:
        with torch.no_grad():
            anchor_dist = anchor.distribution(obs)
        held = dist
        if anchor_actions is not None and anchor_actions < config.action_dim:
            # a Gaussian (widen_policy_state widens the linear one only): its first components
            k = anchor_actions
            anchor_dist = torch.distributions.Normal(anchor_dist.loc[..., :k],
                                                     anchor_dist.scale[..., :k])
            held = torch.distributions.Normal(dist.loc[..., :k], dist.scale[..., :k])
        anchor_kl = torch.distributions.kl_divergence(anchor_dist, held).sum(-1).mean()
        loss = loss + config.anchor_coef * anchor_kl
        terms['anchor_kl'] = anchor_kl
    with torch.no_grad():
        # k3 estimator of KL(old || new) (Schulman's blog, as CleanRL / SB3).
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clip_fraction = ((ratio - 1.0).abs() > config.clip_eps).float().mean()
    terms.update(policy_loss=policy_loss, value_loss=value_loss, entropy=entropy,
                 approx_kl=approx_kl, clip_fraction=clip_fraction, loss=loss)
    return loss, terms


def normalize_advantages(advantages: np.ndarray) -> np.ndarray:
    """Zero mean, unit (population) std over the whole rollout, as the reference does."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def ppo_update(model: ActorCritic, optimizer: torch.optim.Optimizer, rollout: Rollout,
               config: PPOConfig, generator: torch.Generator,
               anchor: ActorCritic | None = None,
               anchor_actions: int | None = None) -> dict[str, float]:
    """Run `epochs` passes of shuffled minibatches; return the mean of each loss term.

    `anchor`: the frozen policy of `anchor_coef` (None: no anchor term), holding the first
    `anchor_actions` action components (None: all).
    """
    n = rollout.obs.shape[0]
    advantages = rollout.advantages
    if config.advantage_norm is AdvantageNorm.ROLLOUT:
        advantages = torch.from_numpy(normalize_advantages(advantages.numpy()))
    totals: dict[str, float] = {}
    count = 0
    for _epoch in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        for start in range(0, n, config.batch_size):
            mb = order[start:start + config.batch_size]
            mb_advantages = advantages[mb]
            if config.advantage_norm is AdvantageNorm.MINIBATCH and len(mb) > 1:
                mb_advantages = (mb_advantages - mb_advantages.mean()) / (
                    mb_advantages.std() + 1e-8)
            loss, terms = ppo_loss(model, rollout.obs[mb], rollout.actions[mb],
                                   rollout.log_probs[mb], mb_advantages,
                                   rollout.returns[mb], config, anchor, anchor_actions)
            optimizer.zero_grad()
            loss.backward()
            if config.max_grad_norm > 0.0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
            optimizer.step()
            for name, value in terms.items():
                totals[name] = totals.get(name, 0.0) + value.item()
            count += 1
    return {name: total / count for name, total in totals.items()}
