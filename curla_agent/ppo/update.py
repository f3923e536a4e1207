"""One PPO-Clip update over a rollout (Schulman et al. 2017; paper eq 10-11).

The loss and its gradient with respect to the two networks' outputs are written out in
numpy (`ppo_loss_grads`), and the MLPs are backpropagated by hand (`policy.mlp_backward`).
On this project's 2-core CPU, autograd's per-op cost (about 1.2 ms for the ~40 small
tensor ops of one minibatch's loss) was a fifth of the update; without it one update of a
Table 2 rollout takes about 47 ms instead of 63 (`curla agent bench`). The tests check
both the gradient and whole updates against autograd on the same loss.
"""

from typing import NamedTuple

import numpy as np
import torch

from curla_agent.ppo.config import PPOConfig
from curla_agent.ppo.policy import HALF_LOG_2PI, HALF_LOG_2PI_E, ActorCritic, mlp_backward

LOSS_TERMS = ('policy_loss', 'value_loss', 'entropy', 'approx_kl', 'clip_fraction', 'loss')
"""The names of the per-minibatch figures `ppo_loss_grads` returns, in order."""


class Rollout(NamedTuple):
    """One rollout with its GAE advantages and returns.

    The observations are a tensor (the networks' input), the rest float32 numpy arrays.
    """

    obs: torch.Tensor
    actions: np.ndarray
    log_probs: np.ndarray
    advantages: np.ndarray
    returns: np.ndarray


class LossGrads(NamedTuple):
    """The loss terms of one minibatch and the gradient of the total loss."""

    terms: np.ndarray
    """float64, one value per `LOSS_TERMS` name."""
    d_head: np.ndarray
    """d loss / d mean-head output, (batch, action_dim)."""
    d_value: np.ndarray
    """d loss / d V(s), (batch,)."""
    d_log_std: np.ndarray
    """d loss / d log_std, (action_dim,)."""


def clipped_surrogate(ratio: np.ndarray, advantages: np.ndarray,
                      clip_eps: float) -> tuple[float, np.ndarray]:
    """Return the negated clipped objective L of eq 11 and its gradient d L / d ratio.

    L = mean(max(-A * ratio, -A * clip(ratio, 1 - eps, 1 + eps))). Where the clipped term is
    the larger one, ratio lies outside the clip range and the gradient is 0; elsewhere it
    is -A / batch (in the range both terms are equal and both pass -A).
    """
    unclipped = -advantages * ratio
    clipped = -advantages * np.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
    loss = float(np.maximum(unclipped, clipped).mean())
    d_ratio = np.where(unclipped >= clipped, -advantages, 0.0) / len(ratio)
    return loss, d_ratio.astype(ratio.dtype)


def ppo_loss_grads(head: np.ndarray, value: np.ndarray, log_std: np.ndarray,
                   actions: np.ndarray, old_log_probs: np.ndarray, advantages: np.ndarray,
                   returns: np.ndarray, config: PPOConfig) -> LossGrads:
    """The PPO loss of one minibatch and its gradient, in numpy.

    `head` is the mean-head output, `value` V(s), `log_std` the policy's (all float32).

        mu = head (squashed), or center + half_range * tanh(head) (clipped)
        log pi(a|s) = sum_j -z_j^2 / 2 - log sigma_j - log(2 pi) / 2,  z = (a - mu) / sigma
        ratio = exp(log pi(a|s) - log pi_old(a|s))
        loss = L_clip(ratio, A) + c_v * mean((V - R)^2) - c_e * H,  H = sum_j log sigma_j + c

    With g = d L_clip / d log pi = ratio * d L_clip / d ratio (see `clipped_surrogate`):
    d loss / d mu = g * z / sigma, d loss / d log sigma_j = sum_i g_i (z_ij^2 - 1) - c_e,
    d loss / d V = 2 c_v (V - R) / batch, and d mu / d head = half_range * (1 - tanh^2).
    """
    batch = len(value)
    inv_std = np.exp(-log_std)
    if config.action_distribution == 'squashed':
        mean = head
    else:
        low = np.asarray(config.action_low, np.float32)
        high = np.asarray(config.action_high, np.float32)
        half_range = (high - low) / 2
        tanh_head = np.tanh(head)
        mean = (high + low) / 2 + half_range * tanh_head
    z = (actions - mean) * inv_std
    log_prob = (-0.5 * z * z - log_std).sum(-1) - HALF_LOG_2PI * head.shape[1]
    log_ratio = log_prob - old_log_probs
    ratio = np.exp(log_ratio)
    policy_loss, d_ratio = clipped_surrogate(ratio, advantages, config.clip_eps)
    d_log_prob = (d_ratio * ratio)[:, None]
    d_mean = d_log_prob * z * inv_std
    d_head = d_mean if config.action_distribution == 'squashed' else (
        d_mean * half_range * (1.0 - tanh_head * tanh_head))
    d_log_std = (d_log_prob * (z * z - 1.0)).sum(0) - config.entropy_coef
    error = value - returns
    value_loss = float((error * error).mean())
    d_value = error * (2.0 * config.value_coef / batch)
    entropy = float((log_std + HALF_LOG_2PI_E).sum())
    loss = policy_loss + config.value_coef * value_loss - config.entropy_coef * entropy
    # k3 estimator of KL(old || new) (Schulman's blog, as CleanRL / SB3).
    approx_kl = float(((ratio - 1.0) - log_ratio).mean())
    clip_fraction = float((np.abs(ratio - 1.0) > config.clip_eps).mean())
    terms = np.array([policy_loss, value_loss, entropy, approx_kl, clip_fraction, loss])
    return LossGrads(terms, d_head.astype(np.float32), d_value.astype(np.float32),
                     d_log_std.astype(np.float32))


def normalize_advantages(advantages: np.ndarray) -> np.ndarray:
    """Zero mean, unit (population) std over the whole rollout, as the reference does."""
    return (advantages - advantages.mean()) / (advantages.std() + 1e-8)


def ppo_update(
    model: ActorCritic,
    optimizer: torch.optim.Optimizer,
    rollout: Rollout,
    config: PPOConfig,
    generator: torch.Generator,
) -> dict[str, float]:
    """Run `epochs` passes of shuffled minibatches; return the mean of each loss term."""
    n = rollout.obs.shape[0]
    advantages = normalize_advantages(rollout.advantages).astype(np.float32)
    log_std = model.log_std
    terms = []
    for _epoch in range(config.epochs):
        order = torch.randperm(n, generator=generator)
        # One gather per epoch; the minibatches are then contiguous slices.
        obs, rows = rollout.obs[order], order.numpy()
        actions, old_log_probs = rollout.actions[rows], rollout.log_probs[rows]
        epoch_advantages, returns = advantages[rows], rollout.returns[rows]
        for start in range(0, n, config.batch_size):
            mb = slice(start, start + config.batch_size)
            pi_acts = model.pi_forward(obs[mb])
            vf_acts = model.vf_forward(obs[mb])
            grads = ppo_loss_grads(
                pi_acts[-1].numpy(), vf_acts[-1].numpy()[:, 0], log_std.detach().numpy(),
                actions[mb], old_log_probs[mb], epoch_advantages[mb], returns[mb], config,
            )
            # Every gradient is overwritten in place (see policy.flatten_parameters).
            log_std.grad.copy_(torch.from_numpy(grads.d_log_std))
            mlp_backward(model.pi_layers, pi_acts, torch.from_numpy(grads.d_head))
            mlp_backward(model.vf_layers, vf_acts, torch.from_numpy(grads.d_value[:, None]))
            if config.max_grad_norm > 0.0:
                torch.nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
            optimizer.step()
            terms.append(grads.terms)
    return dict(zip(LOSS_TERMS, np.mean(terms, axis=0).tolist(), strict=True))
