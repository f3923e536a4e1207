"""Rollout storage and generalized advantage estimation (GAE, Schulman et al. 2016)."""

import numpy as np


def compute_gae(rewards, values, dones, last_value, gamma, lam):
    """Return `(advantages, returns)` of one rollout as float64 numpy arrays.

    `rewards[t]`, `values[t]` = V(s_t) and `dones[t]` describe transition t; `dones[t] = 1`
    means the episode ended after step t, so s_{t+1} is not bootstrapped and the advantage
    chain is cut there. `last_value` = V(s_T) is the value of the state after the last
    transition (ignored when `dones[-1] = 1`).

        delta_t = r_t + gamma * (1 - done_t) * V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma * lam * (1 - done_t) * A_{t+1}
        R_t     = A_t + V(s_t)
    """
    rewards = np.asarray(rewards, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    dones = np.asarray(dones, dtype=np.float64)
    if not rewards.shape == values.shape == dones.shape or rewards.ndim != 1:
        raise ValueError(
            f'rewards, values and dones must be 1-D of one length, got shapes '
            f'{rewards.shape}, {values.shape}, {dones.shape}'
        )
    advantages = np.zeros_like(rewards)
    next_value = float(last_value)
    next_advantage = 0.0
    for t in reversed(range(len(rewards))):
        not_done = 1.0 - dones[t]
        delta = rewards[t] + gamma * not_done * next_value - values[t]
        next_advantage = delta + gamma * lam * not_done * next_advantage
        advantages[t] = next_advantage
        next_value = values[t]
    return advantages, advantages + values


class RolloutBuffer:
    """Fixed-capacity store of one rollout's transitions (numpy, float32)."""

    def __init__(self, capacity: int, obs_dim: int, action_dim: int):
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), np.float32)
        self.actions = np.zeros((capacity, action_dim), np.float32)
        self.log_probs = np.zeros(capacity, np.float32)
        self.values = np.zeros(capacity, np.float32)
        self.rewards = np.zeros(capacity, np.float32)
        self.dones = np.zeros(capacity, np.float32)
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def full(self) -> bool:
        """True when the rollout holds `capacity` transitions."""
        return self.size >= self.capacity

    def add(self, obs, action, log_prob: float, value: float, reward: float, done: bool):
        """Append one transition; raise IndexError when full (update first)."""
        if self.full():
            raise IndexError(f'rollout buffer is full ({self.capacity}); call update() first')
        i = self.size
        self.obs[i] = obs
        self.actions[i] = action
        self.log_probs[i] = log_prob
        self.values[i] = value
        self.rewards[i] = reward
        self.dones[i] = float(done)
        self.size += 1

    def at_episode_end(self) -> bool:
        """True when empty or when the last transition ends an episode (nothing chains on)."""
        return self.size == 0 or bool(self.dones[self.size - 1])

    def cut(self, bootstrap_value: float, gamma: float) -> bool:
        """End the chain after the last transition as a truncation bootstrapped by V(s').

        Used when the transition that would follow cannot be recorded (bad input, a skipped
        step, a reset without done): adding gamma * V(s') to the last reward and marking it
        done gives that transition the same one-step target as if it continued, and keeps
        GAE from chaining it to an unrelated next transition. Returns False when empty.
        """
        if self.at_episode_end():
            return False
        self.rewards[self.size - 1] += gamma * bootstrap_value
        self.dones[self.size - 1] = 1.0
        return True

    def clear(self) -> None:
        """Forget every transition (after an update)."""
        self.size = 0

    _FIELDS = ('obs', 'actions', 'log_probs', 'values', 'rewards', 'dones')

    def state_dict(self) -> dict:
        """The stored transitions as tensors (a checkpoint's `rollouts` entry)."""
        import torch

        return {name: torch.from_numpy(getattr(self, name)[:self.size].copy())
                for name in self._FIELDS}

    def load_state_dict(self, state: dict) -> bool:
        """Hold exactly the transitions of `state_dict()`; False (and empty) if they do not fit.

        They do not fit a buffer of other dimensions or a smaller capacity (a resume with
        a shorter horizon): then the rollout starts empty, as before rollouts were kept.
        """
        self.clear()
        try:
            arrays = {name: state[name].numpy() for name in self._FIELDS}
        except (KeyError, AttributeError, TypeError):
            return False
        size = len(arrays['obs'])
        if size > self.capacity or any(
                arrays[name].shape[1:] != getattr(self, name).shape[1:]
                or len(arrays[name]) != size for name in self._FIELDS):
            return False
        for name, values in arrays.items():
            getattr(self, name)[:size] = values
        self.size = size
        return True
