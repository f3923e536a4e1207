"""`curla agent bench`: how long the PPO learner takes to act and to update."""

import os
import platform
import statistics
import time

import numpy as np
import torch

from curla_agent.ppo import PPOConfig, PPOLearner


def _time_updates(learner, obs_dim: int, repeats: int, rng) -> list[float]:
    out = []
    for _ in range(repeats + 1):  # the first update warms up
        for t in range(learner.config.horizon):
            obs = rng.standard_normal(obs_dim).astype('float32')
            act = learner.act(obs)
            learner.add(obs, act.raw_action, act.log_prob, act.value, 1.0, done=(t == 99))
        start = time.perf_counter()
        learner.update(obs)
        out.append((time.perf_counter() - start) * 1e3)
    return out[1:]


def bench_ppo(acts: int = 2000, repeats: int = 7, two_threads: bool = False,
              action_distribution: str = 'clipped') -> dict:
    """Act latency (batch 1, 1 thread) over `acts` calls, median update of `repeats`.

    The policy is Table 2's with the given `PPOConfig.action_distribution`.
    """
    config = PPOConfig(action_distribution=action_distribution)
    rng = np.random.default_rng(0)
    torch.set_num_threads(1)
    learner = PPOLearner(config)
    obs = rng.standard_normal(config.obs_dim).astype(np.float32)
    for _ in range(100):
        learner.act(obs)
    act_ms = []
    for _ in range(acts):
        start = time.perf_counter()
        learner.act(obs)
        act_ms.append((time.perf_counter() - start) * 1e3)
    update_1 = _time_updates(learner, config.obs_dim, repeats, rng)
    update_2 = None
    if two_threads:
        torch.set_num_threads(2)
        update_2 = _time_updates(learner, config.obs_dim, repeats, rng)
        torch.set_num_threads(1)
    return {
        'act_ms_p50': round(statistics.median(act_ms), 4),
        'act_ms_p90': round(float(np.percentile(act_ms, 90)), 4),
        'update_ms': round(statistics.median(update_1), 2),
        'update_ms_2threads': round(statistics.median(update_2), 2) if update_2 else None,
        'load_avg_1min': round(os.getloadavg()[0], 2),
        'targets': {'act_ms': 0.5, 'update_ms': 50.0},
        'config': {'action_distribution': config.action_distribution.value,
                   'horizon': config.horizon, 'batch_size': config.batch_size,
                   'epochs': config.epochs, 'pi_hidden': config.pi_hidden,
                   'vf_hidden': config.vf_hidden, 'obs_dim': config.obs_dim},
        'machine': {'cpus': os.cpu_count(), 'processor': platform.processor() or
                    platform.machine(), 'torch': torch.__version__},
    }
