"""Validate the PPO core on gymnasium Pendulum-v1 through the same OnlineAgent the node uses.

Prints one JSON line per evaluation (mean deterministic return of 10 episodes against env
steps), then writes bench/results/ppo_pendulum.json and .png.

Reference: rl-baselines3-zoo benchmark.md lists PPO on Pendulum-v1 at -172.2 +/- 104.2
(100k steps, deterministic, 4 envs x 1024 steps, gSDE). Hyperparameters here follow the
zoo's tuned Pendulum entry where our core has the knob (gamma 0.9, lambda 0.95, 10 epochs,
clip 0.2, no entropy bonus, batch 64) with one env, horizon 1024, (64, 64) ReLU MLPs,
initial sigma 1.0, gradient clip 0.5 (SB3's default), no gSDE, and two changes that made
it stable here: lr 3e-4 (the zoo's 1e-3 learned as fast but collapsed repeatedly) and
training rewards scaled by 0.1 (returns reach -1600; evaluation reports raw returns).

    .venv/bin/python bench/ppo_pendulum.py --steps 81920 --seeds 0 1
"""

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from curla_agent.online import AgentMode, OnlineAgent, OnlineConfig
from curla_agent.ppo import PPOConfig
from curla_agent.ppo.config import ActionDistribution

PENDULUM = dict(
    batch_size=64, entropy_coef=0.0, gae_lambda=0.95, initial_std=1.0, epochs=10, gamma=0.9,
    value_coef=1.0, lr=3e-4, clip_eps=0.2, horizon=1024, z_dim=3, n_measurements=0,
    action_low=(-2.0,), action_high=(2.0,), pi_hidden=(64, 64), vf_hidden=(64, 64),
    max_grad_norm=0.5,
)


def evaluate(agent: OnlineAgent, env: gym.Env, episodes: int, seed: int) -> list[float]:
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        total, done = 0.0, False
        while not done:
            action = agent.learner.act(obs.astype(np.float32), deterministic=True).action
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return returns


def train(seed: int, steps: int, eval_every: int, eval_episodes: int, reward_scale: float,
          overrides: dict):
    torch.manual_seed(seed)
    agent = OnlineAgent(PPOConfig(seed=seed, **{**PENDULUM, **overrides}),
                        OnlineConfig(measurement_scale=()), AgentMode.TRAIN)
    env, eval_env = gym.make('Pendulum-v1'), gym.make('Pendulum-v1')
    curve = []
    obs, _ = env.reset(seed=seed)
    k, reward, done, truncated, env_steps = 0, 0.0, False, False, 0
    start = time.perf_counter()
    while True:
        if env_steps % eval_every == 0 and (not curve or curve[-1]['steps'] != env_steps):
            rets = evaluate(agent, eval_env, eval_episodes, seed=10_000 + env_steps)
            point = dict(seed=seed, steps=env_steps, mean_return=float(np.mean(rets)),
                         std_return=float(np.std(rets)), updates=agent.learner.n_updates,
                         wall_s=round(time.perf_counter() - start, 1))
            curve.append(point)
            print(json.dumps(point), flush=True)
            if env_steps >= steps:
                break
        action = agent.on_step(obs, np.zeros(0, np.float32), reward, done, k,
                               truncated=truncated).action
        if action is None:
            obs, _ = env.reset()
            k, reward, done, truncated = 0, 0.0, False, False
            continue
        obs, r, terminated, trunc, _ = env.step(action)
        env_steps += 1
        k += 1
        reward = float(r) * reward_scale  # what the learner sees; evaluation reports raw returns
        done, truncated = terminated or trunc, trunc and not terminated
    return curve


def plot(curves: dict[int, list[dict]], path: Path, reference: float) -> None:
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for seed, curve in curves.items():
        ax.plot([p['steps'] for p in curve], [p['mean_return'] for p in curve],
                label=f'seed {seed}')
    ax.axhline(reference, color='k', ls='--', lw=1, label='rl-zoo PPO (100k steps)')
    ax.set_xlabel('env steps')
    ax.set_ylabel('mean deterministic return (10 episodes)')
    ax.set_title('curla_agent PPO on Pendulum-v1')
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=300_000)
    parser.add_argument('--seeds', type=int, nargs='+', default=[0])
    parser.add_argument('--eval-every', type=int, default=10_240)
    parser.add_argument('--eval-episodes', type=int, default=10)
    parser.add_argument('--out', type=Path, default=Path(__file__).parent / 'results')
    parser.add_argument('--reward-scale', type=float, default=0.1,
                        help='multiply training rewards (Pendulum returns reach -1600)')
    parser.add_argument('--lr', type=float, default=PENDULUM['lr'])
    parser.add_argument('--action-distribution', choices=[d.value for d in ActionDistribution],
                        default='clipped', help="PPOConfig.action_distribution (default the "
                        "reference's clipped Gaussian)")
    args = parser.parse_args(argv)
    overrides = {'lr': args.lr, 'action_distribution': args.action_distribution}
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    reference = -172.225
    curves = {}
    for seed in args.seeds:
        curves[seed] = train(seed, args.steps, args.eval_every, args.eval_episodes,
                             args.reward_scale, overrides)
        finals = {s: c[-1]['mean_return'] for s, c in curves.items()}
        summary = dict(
            task='Pendulum-v1', hyperparameters={**PENDULUM, **overrides},
            reward_scale=args.reward_scale, steps=args.steps,
            eval_every=args.eval_every, eval_episodes=args.eval_episodes,
            machine='2-core CPU shared with other jobs, no GPU, torch 1 thread',
            reference=dict(source='DLR-RM/rl-baselines3-zoo benchmark.md', algo='ppo',
                           mean_reward=reference, std_reward=104.159, n_timesteps=100_000),
            final_mean_return=finals, curves=curves,
        )
        (args.out / 'ppo_pendulum.json').write_text(json.dumps(summary, indent=1))
        plot(curves, args.out / 'ppo_pendulum.png', reference)
    return 0


if __name__ == '__main__':
    sys.exit(main())
