"""PPO-Clip for the CuRLA agent: config, policy, rollout buffer + GAE, update, learner."""

from curla_agent.ppo.buffer import RolloutBuffer, compute_gae
from curla_agent.ppo.checkpoint import load_checkpoint, save_checkpoint
from curla_agent.ppo.config import PPOConfig
from curla_agent.ppo.learner import Act, PPOLearner, explained_variance
from curla_agent.ppo.policy import ActorCritic
from curla_agent.ppo.update import (
    Rollout,
    clipped_surrogate,
    normalize_advantages,
    ppo_loss,
    ppo_update,
)

__all__ = [
    'Act', 'ActorCritic', 'PPOConfig', 'PPOLearner', 'Rollout', 'RolloutBuffer',
    'clipped_surrogate', 'compute_gae', 'explained_variance', 'load_checkpoint',
    'normalize_advantages', 'ppo_loss', 'ppo_update', 'save_checkpoint',
]
