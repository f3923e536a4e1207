"""Our PPO against Stable-Baselines3's PPO on the same driving task and Table 2 settings.

Both learners drive one env built from our own cores, wired exactly as the in-process loop
(`curla_trainer.inprocess.run_episode`) wires them: World (curla.yaml's sim section), the
shipped segmentation encoder (ONNX Runtime, 1 thread) and a TrainerCore (agent curla,
stage 1 only, no traffic, every training episode from the lap start, no evaluation). The
observation is the 64-d latent plus (steer, throttle, speed / v_max); the reward, episode
rules and -10 failure endings are the trainer core's.

- `sb3`: stable_baselines3.PPO('MlpPolicy') on `CoreDrivingEnv` (a gymnasium Env);
- `ours`: curla_agent.online.OnlineAgent through `run_episode` itself, which is the env's
  dynamics (`--check` asserts the two give bit-identical observations, rewards and endings).

One learner and one seed per process (two can run side by side on two cores):

    .venv/bin/python bench/sb3_compare.py --check
    .venv/bin/python bench/sb3_compare.py --learner sb3 --steps 60000 --seed 0 \
        --out bench/results/sb3_compare/sb3_s0.json
    .venv/bin/python bench/sb3_compare.py --learner ours --steps 60000 --seed 0 \
        --ours-set advantage_norm=minibatch --out bench/results/sb3_compare/ours_mb_s0.json
    .venv/bin/python bench/sb3_compare.py summarize bench/results/sb3_compare/*.json

Summary figures per run: `steps_to_plateau` (environment steps at the end of the first
training episode that drove >= 385 m, the 0.26-lap plateau before the 60 m curve),
`steps_past_curve` (>= 500 m), `max_laps`, `finished_3_laps`, `final_10_mean_laps`.
"""

import argparse
import dataclasses
import enum
import json
import math
import os
import platform
import statistics
import sys
import time
import typing
from importlib import metadata
from pathlib import Path

import gymnasium as gym
import numpy as np

from curla_sim.configtools import parse_enum
from curla_sim.track import DEFAULT_TRACK

PLATEAU_M = 385.0
"""The 0.26-lap plateau: the distance to the 60 m curve (issue 15)."""
PAST_CURVE_M = 500.0
"""Through the curve."""
HUGE = 10**9
"""Training episodes and switch episode: the budget is in steps, stage 2 never comes."""

TABLE2 = dict(n_steps=128, batch_size=32, n_epochs=3, gamma=0.99, gae_lambda=0.95,
              clip_range=0.2, ent_coef=0.01, vf_coef=1.0, learning_rate=1e-4,
              initial_std=0.4, hidden=(500, 300), activation='ReLU')
"""The paper's Table 2 (and the reference networks) in SB3's names."""

SB3_DEFAULTS_KEPT = {
    'normalize_advantage': 'True: per minibatch, (A - mean) / (std + 1e-8), unbiased std '
                           '(ours: advantage_norm=rollout, population std)',
    'adam_eps': '1e-5 (ours: adam_eps=1e-8)',
    'max_grad_norm': '0.5 unless --sb3-max-grad-norm (ours: max_grad_norm=0, off)',
    'ortho_init': 'True: orthogonal weights, zero biases; gain sqrt(2) on hidden layers, '
                  '0.01 on the mean layer, 1 on the value layer (ours: Glorot-uniform, zero '
                  'biases, mean layer N(0, mean_init_scale / fan_in) with scale 0.1)',
    'mean': 'linear and unbounded, starting near 0 (steer 0, throttle 0 at the box edge); '
            'the env gets clip(sample) (ours: center + half_range * tanh(head), starting '
            'at steer 0, throttle 0.5)',
    'log_std': 'one state-independent vector, starting at log(0.4) (as ours)',
    'clip_range_vf': 'None: no value clipping (as ours)',
    'target_kl': 'None: no early stop (as ours)',
    'use_sde': 'False (as ours)',
    'gae': 'float32 buffer (ours: float64 GAE); truncations bootstrapped with '
           'gamma * V(final obs) (as ours)',
    'lr_schedule': 'constant (as ours)',
}
"""What SB3 2.9.2 does by default where Table 2 says nothing: the differences to chase."""


# --- the cores -------------------------------------------------------------------------

def build_cores(seed: int, world=None, encoder=None):
    """(world, encoder, core) wired as `curla_trainer.inprocess.build_loop` wires them."""
    import torch

    from curla_agent.vae.encoder import load_encoder
    from curla_sim.world import SimConfig, World
    from curla_trainer.launch import DEFAULT_PARAMS, load_yaml
    from curla_trainer.trainer import TrainerCore, trainer_config

    torch.set_num_threads(1)
    params = load_yaml(DEFAULT_PARAMS)
    sim_p = params['curla_sim']['ros__parameters']
    trainer_p = params['curla_trainer']['ros__parameters']
    track = trainer_p.get('track', DEFAULT_TRACK)
    if encoder is None:
        encoder = load_encoder('segmentation', threads=1)
    if world is None:
        world = World(SimConfig.from_params({**sim_p, 'track': track}))
    config = trainer_config({
        'agent': 'curla', 'track': track, 'start_policy': 'lap_start', 'traffic': 0,
        'train_episodes': HUGE, 'switch_episode': HUGE, 'eval_every': 0, 'seed': seed,
        'max_episode_steps': 0, 'laps': 3.0,
    })
    config = dataclasses.replace(config, tensorboard=False)
    core = TrainerCore(config, world.track.length)
    return world, encoder, core


def measurement_scale() -> np.ndarray:
    """(steer, throttle, speed) multipliers of `OnlineAgent._observation`."""
    from curla_agent.online import OnlineConfig

    return np.asarray(OnlineConfig().measurement_scale, np.float32)


def observation(latent, measurements, scale: np.ndarray) -> np.ndarray:
    """concat(latent, measurements * scale), float32, as `OnlineAgent._observation`."""
    latent = np.asarray(latent, np.float32).reshape(-1)
    measurements = np.asarray(measurements, np.float32).reshape(-1)
    return np.concatenate([latent, measurements * scale])


def episode_row(record, steps_so_far: int, wall_s: float) -> dict:
    """One training episode of a run's JSON."""
    return dict(steps=int(steps_so_far), episode_steps=int(record.steps),
                laps=float(record.laps), distance_m=float(record.distance_m),
                avg_speed_kmh=float(record.avg_speed_kmh),
                termination=record.termination.value,
                episode_return=float(record.episode_return), wall_s=round(wall_s, 2))


class CoreDrivingEnv(gym.Env):
    """Our driving task as a gymnasium Env: the in-process loop's cores, order and rules.

    reset() starts the trainer core's next plan (lap start, the plan's seed; the `seed`
    argument only seeds gymnasium's np_random) and returns obs_0; step(a_k) clips a_k into
    the box, steps the world and returns obs_{k+1} with the core's reward of state k+1
    (state 0's reward belongs to nothing). terminated = the core's done without its
    truncated (off-lane, stopped: -10 endings); truncated = the core's truncated (3 laps).
    """

    metadata = {'render_modes': []}

    def __init__(self, seed: int = 0, world=None, encoder=None, on_record=None):
        super().__init__()
        self.world, self.encoder, self.core = build_cores(seed, world, encoder)
        self.scale = measurement_scale()
        z_dim = int(self.encoder.z_dim)
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (z_dim + len(self.scale),),
                                                np.float32)
        self.action_space = gym.spaces.Box(np.array([-1.0, 0.0], np.float32),
                                           np.array([1.0, 1.0], np.float32), dtype=np.float32)
        self.on_record = on_record
        self.total_steps = 0
        self.records = []
        self._plan = None
        self._t0 = time.perf_counter()

    def _observe(self, res):
        from curla_trainer.trainer import StepDecision

        latent = self.encoder(res.image)
        status = res.status_values(self.world.episode, self._plan.evaluation)
        decision: StepDecision = self.core.on_step(status, res.sim_time_ns)
        return observation(latent, res.status.measurements(), self.scale), decision

    def _finished(self, record) -> dict:
        self._plan = None
        row = episode_row(record, self.total_steps, time.perf_counter() - self._t0)
        self.records.append(row)
        if self.on_record is not None:
            self.on_record(row)
        return row

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        from curla_sim.types import EpisodeConfig

        super().reset(seed=seed)
        self.finish()
        plan = self.core.next_plan()
        if plan is None:
            raise RuntimeError('the trainer core has no episode left')
        self.core.begin(plan)
        self._plan = plan
        res = self.world.reset(EpisodeConfig(seed=plan.seed, traffic=plan.traffic,
                                             start_s=plan.start_s, evaluation=plan.evaluation))
        obs, decision = self._observe(res)
        if decision.done:
            raise RuntimeError(f'episode {plan.episode} ended at state 0')
        return obs, {'episode': plan.episode, 'seed': plan.seed}

    def step(self, action):
        from curla_sim.types import Control

        if self._plan is None:
            raise RuntimeError('step() outside an episode; call reset() first')
        a = np.clip(np.asarray(action, np.float32).reshape(-1), self.action_space.low,
                    self.action_space.high)
        res = self.world.step(Control(float(a[0]), float(a[1])))
        obs, decision = self._observe(res)
        self.total_steps += 1
        info = {}
        if decision.done:
            info['episode_row'] = self._finished(decision.record)
        terminated = bool(decision.done and not decision.truncated)
        return obs, float(decision.reward), terminated, bool(decision.truncated), info

    def finish(self) -> None:
        """End an unfinished episode (aborted, a truncation) and record it."""
        if self._plan is not None:
            record = self.core.abort()
            self._plan = None
            if record is not None:
                self._finished(record)

    def close(self) -> None:
        self.world.close()


# --- the check -------------------------------------------------------------------------

def check_action(episode: int, k: int) -> np.ndarray:
    """A fixed action sequence, out of the box at times (the env must clip it).

    Episode 0 drives straight at full throttle, then steers hard right (off-lane); episode
    1 never opens the throttle (stopped after 5 s); episode 2 weaves and leaves the lane;
    episode 3 drives straight until the check cuts it (aborted).
    """
    if episode == 3:
        return np.array([0.0, 0.6], np.float32)
    if episode == 0:
        return np.array([0.0 if k < 60 else 1.7, 1.4], np.float32)
    if episode == 1:
        return np.array([0.2 * math.sin(k / 7.0), -0.5 if k % 3 else 0.0], np.float32)
    return np.array([0.8 * math.sin(k / 9.0) - 0.3, 0.7], np.float32)


class ScriptedAgent:
    """An agent for `run_episode` that plays `check_action` and records what it is fed."""

    def __init__(self, scale: np.ndarray, low: np.ndarray, high: np.ndarray):
        self.scale, self.low, self.high = scale, low, high
        self.episode = -1
        self.trace: list[list[tuple]] = []

    def set_mode(self, mode) -> None:
        self.mode = mode

    def on_step(self, latent, measurements, reward, done, step, truncated=False):
        if step == 0:
            self.episode += 1
            self.trace.append([])
        self.trace[-1].append((observation(latent, measurements, self.scale), float(reward),
                               bool(done), bool(truncated)))
        if done:
            return None
        # What OnlineAgent hands run_episode: an action already in the box.
        return np.clip(check_action(self.episode, step), self.low, self.high)


CHECK_CAPS = (2000, 2000, 2000, 150)
"""States per check episode before it is cut (the last one is cut)."""


def run_check(caps: tuple[int, ...] = CHECK_CAPS) -> int:
    """Assert CoreDrivingEnv == run_episode: observations, rewards, endings, records."""
    from curla_trainer.inprocess import run_episode

    t0 = time.perf_counter()
    env = CoreDrivingEnv(seed=0)
    world_ref, encoder, core_ref = build_cores(0, encoder=env.encoder)
    agent = ScriptedAgent(env.scale, env.action_space.low, env.action_space.high)
    episodes = len(caps)
    ref_records = []
    for cap in caps:
        record, _ = run_episode(world_ref, encoder, agent, core_ref, max_steps=cap)
        ref_records.append(record)
    world_ref.close()

    env_trace, env_records = [], []
    for ep in range(episodes):
        obs, _ = env.reset(seed=123)
        trace, k, done = [(obs, 0.0, False, False)], 0, False
        while not done:
            if len(trace) >= caps[ep]:
                env.finish()
                break
            obs, reward, terminated, truncated, _ = env.step(check_action(ep, k))
            done = terminated or truncated
            trace.append((obs, reward, done, truncated))
            k += 1
        env_trace.append(trace)
        env_records.append(env.core.records[-1])

    def row(record):
        return {k: v for k, v in record.as_row().items() if k != 'wall_time_s'}

    lines = []
    for ep in range(episodes):
        ref, got = agent.trace[ep], env_trace[ep]
        assert len(ref) == len(got), f'episode {ep}: {len(ref)} states vs {len(got)}'
        for k, (a, b) in enumerate(zip(ref, got, strict=True)):
            assert a[0].dtype == b[0].dtype == np.float32, f'episode {ep} state {k}: dtype'
            assert np.array_equal(a[0], b[0]), f'episode {ep} state {k}: observations differ'
            assert a[1:] == b[1:], f'episode {ep} state {k}: {a[1:]} vs {b[1:]}'
        assert row(ref_records[ep]) == row(env_records[ep]), f'episode {ep}: records differ'
        rec = ref_records[ep]
        last_reward = ref[-1][1]
        lines.append(f'  episode {ep}: {len(ref)} states, {rec.termination.value}, last reward '
                     f'{last_reward:g}, return {rec.episode_return:.4f}, '
                     f'{rec.distance_m:.1f} m, obs dim {ref[0][0].shape[0]}')
        if rec.termination.is_failure:
            assert last_reward == -10.0, f'episode {ep}: failure ending reward {last_reward}'

    from stable_baselines3.common.env_checker import check_env

    check_env(env, warn=True)
    env.close()
    print('\n'.join(lines))
    print(f'check: identical ({episodes} episodes, {time.perf_counter() - t0:.1f} s; '
          'SB3 check_env passed)')
    return 0


# --- learners --------------------------------------------------------------------------

def parse_value(text: str, annotation):
    """`text` as a value of the dataclass field type `annotation`."""
    origin = typing.get_origin(annotation)
    if origin is tuple:
        args = [a for a in typing.get_args(annotation) if a is not Ellipsis]
        kind = args[0] if args else float
        return tuple(kind(part) for part in text.split(',') if part.strip())
    if annotation is bool:
        if text.strip().lower() in ('1', 'true', 'yes', 'on'):
            return True
        if text.strip().lower() in ('0', 'false', 'no', 'off'):
            return False
        raise ValueError(f'not a boolean: {text!r}')
    if annotation in (int, float, str):
        return annotation(text)
    if isinstance(annotation, type) and issubclass(annotation, enum.Enum):
        # checked here, kept as its name: PPOConfig turns it into the member, and the
        # run's JSON records it as written
        return parse_enum(annotation, text).value  # its error is a ValueError
    raise ValueError(f'cannot parse a {annotation!r} field')


def ours_overrides(pairs: list[str]) -> dict:
    """--ours-set KEY=VALUE pairs as PPOConfig fields of the right type."""
    from curla_agent.ppo.config import PPOConfig

    fields = {f.name: f.type for f in dataclasses.fields(PPOConfig)}
    fixed = {'z_dim', 'n_measurements', 'action_low', 'action_high', 'seed'}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition('=')
        key = key.strip()
        if not sep or key not in fields:
            raise SystemExit(f'--ours-set {pair!r}: expected KEY=VALUE with KEY a PPOConfig '
                             f'field ({", ".join(sorted(set(fields) - fixed))})')
        if key in fixed:
            raise SystemExit(f'--ours-set {key}: fixed by the task (or by --seed)')
        try:
            out[key] = parse_value(value, fields[key])
        except ValueError as exc:
            raise SystemExit(f'--ours-set {pair!r}: {exc}') from None
    return out


class Recorder:
    """The run's episode rows; rewrites the JSON every `every` episodes (atomic)."""

    def __init__(self, out: Path | None, header: dict, every: int = 10, echo: bool = True):
        self.out, self.header, self.every, self.echo = out, header, every, echo
        self.rows: list[dict] = []
        self.t0 = time.perf_counter()

    def __call__(self, row: dict) -> None:
        self.rows.append(row)
        if self.echo:
            print(f"{len(self.rows):>4} steps {row['steps']:>6} laps {row['laps']:6.3f} "
                  f"{row['distance_m']:7.1f} m {row['avg_speed_kmh']:5.1f} km/h "
                  f"{row['termination']:<9} return {row['episode_return']:8.2f}", flush=True)
        if self.out is not None and len(self.rows) % self.every == 0:
            self.write(complete=False)

    def result(self, complete: bool, extra: dict | None = None) -> dict:
        wall = time.perf_counter() - self.t0
        steps = self.rows[-1]['steps'] if self.rows else 0
        return {**self.header, **(extra or {}), 'complete': complete,
                'summary': summarize_rows(self.rows, steps, wall),
                'episodes': self.rows}

    def write(self, complete: bool, extra: dict | None = None) -> dict:
        data = self.result(complete, extra)
        if self.out is not None:
            self.out.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.out.with_suffix(self.out.suffix + '.tmp')
            tmp.write_text(json.dumps(data, indent=1))
            os.replace(tmp, self.out)
        return data


def summarize_rows(rows: list[dict], steps: int, wall_s: float) -> dict:
    """The run's figures from its episode rows (the last one may be a cut episode)."""
    def first_steps(distance):
        return next((r['steps'] for r in rows if r['distance_m'] >= distance), None)

    whole = [r for r in rows if r['termination'] != 'aborted']
    final = whole[-10:]
    return dict(
        steps_to_plateau=first_steps(PLATEAU_M),
        steps_past_curve=first_steps(PAST_CURVE_M),
        max_laps=max((r['laps'] for r in rows), default=0.0),
        max_distance_m=max((r['distance_m'] for r in rows), default=0.0),
        finished_3_laps=sum(r['termination'] == 'laps_done' for r in rows),
        final_10_mean_laps=(sum(r['laps'] for r in final) / len(final)) if final else None,
        episodes=len(rows),
        steps_run=int(steps),
        wall_s=round(wall_s, 1),
        steps_per_s=round(steps / wall_s, 1) if wall_s > 0 else None,
    )


def machine_info() -> dict:
    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    cpu = platform.processor()
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                cpu = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return dict(platform=platform.platform(), cpu=cpu, cpus=os.cpu_count(),
                python=platform.python_version(), loadavg_start=list(os.getloadavg()),
                torch_threads=1,
                versions={n: version(n) for n in ('torch', 'stable-baselines3', 'numpy',
                                                  'gymnasium', 'pybullet', 'onnxruntime')})


def sb3_kwargs(max_grad_norm: float, seed: int) -> dict:
    """PPO(...) keyword arguments: Table 2, SB3's defaults for the rest."""
    import torch

    return dict(
        learning_rate=TABLE2['learning_rate'], n_steps=TABLE2['n_steps'],
        batch_size=TABLE2['batch_size'], n_epochs=TABLE2['n_epochs'], gamma=TABLE2['gamma'],
        gae_lambda=TABLE2['gae_lambda'], clip_range=TABLE2['clip_range'],
        ent_coef=TABLE2['ent_coef'], vf_coef=TABLE2['vf_coef'], max_grad_norm=max_grad_norm,
        policy_kwargs=dict(net_arch=dict(pi=list(TABLE2['hidden']), vf=list(TABLE2['hidden'])),
                           activation_fn=torch.nn.ReLU,
                           log_std_init=math.log(TABLE2['initial_std'])),
        seed=seed, device='cpu', verbose=0,
    )


def train_sb3(steps: int, seed: int, max_grad_norm: float, out: Path | None,
              header: dict) -> dict:
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    kwargs = sb3_kwargs(max_grad_norm, seed)
    shown = {**kwargs, 'policy_kwargs': {**kwargs['policy_kwargs'], 'activation_fn': 'ReLU'}}
    header = {**header, 'settings': {'policy': 'MlpPolicy', **shown},
              'sb3_defaults_kept': SB3_DEFAULTS_KEPT,
              'max_grad_norm_note': f'{max_grad_norm:g} '
              + ('(SB3 default)' if max_grad_norm == 0.5 else '(--sb3-max-grad-norm)')}
    header['label'] = setting_label(header)
    recorder = Recorder(out, header)
    env = CoreDrivingEnv(seed=seed, on_record=recorder)
    model = PPO('MlpPolicy', env, **kwargs)
    torch.set_num_threads(1)
    recorder.t0 = env._t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    env.finish()
    extra = {'n_updates': int(model._n_updates // max(model.n_epochs, 1)),
             'loadavg_end': list(os.getloadavg())}
    env.close()
    return recorder.write(complete=True, extra=extra)


def train_ours(steps: int, seed: int, overrides: dict, out: Path | None,
               header: dict) -> dict:
    import torch

    from curla_agent.online import AgentMode, OnlineAgent, agent_configs
    from curla_sim.configtools import config_to_dict
    from curla_trainer.inprocess import run_episode

    torch.set_num_threads(1)
    ppo, online = agent_configs({'seed': seed})
    ppo = dataclasses.replace(ppo, **overrides)
    agent = OnlineAgent(ppo, online, AgentMode.TRAIN)
    world, encoder, core = build_cores(seed)
    settings = config_to_dict(ppo)
    header = {**header, 'settings': {**settings, 'measurement_scale':
                                     list(online.measurement_scale)},
              'ours_overrides': overrides}
    header['label'] = setting_label(header)
    recorder = Recorder(out, header)
    done = 0
    recorder.t0 = t0 = time.perf_counter()
    while done < steps:
        # max_steps counts states: remaining transitions + 1; the episode that reaches the
        # budget is cut there (aborted, a truncation), as the env's unfinished last one.
        record, _ = run_episode(world, encoder, agent, core, max_steps=steps - done + 1)
        if record is None:
            break
        done += record.steps
        recorder(episode_row(record, done, time.perf_counter() - t0))
    extra = {'n_updates': int(agent.learner.n_updates), 'n_dropped': int(agent.n_dropped),
             'loadavg_end': list(os.getloadavg())}
    world.close()
    return recorder.write(complete=True, extra=extra)


def setting_label(data: dict) -> str:
    """The group a run belongs to: learner and what was changed from the defaults."""
    if data['learner'] == 'sb3':
        return f"sb3 max_grad_norm={data['settings']['max_grad_norm']:g}"
    def text(value):
        if isinstance(value, list | tuple):
            return ','.join(str(v) for v in value)
        return f'{value:g}' if isinstance(value, float) else str(value)

    overrides = data.get('ours_overrides') or {}
    return ' '.join(['ours'] + [f'{k}={text(v)}' for k, v in sorted(overrides.items())])


# --- summary ---------------------------------------------------------------------------

FIGURES = ('steps_to_plateau', 'steps_past_curve', 'max_laps', 'finished_3_laps',
           'final_10_mean_laps', 'steps_per_s')
NEVER = ('steps_to_plateau', 'steps_past_curve')
"""Figures where None means the distance was never reached within the budget."""


def _median(values: list) -> float | None:
    # None = never reached within the budget: counts as infinitely late.
    keyed = [math.inf if v is None else v for v in values]
    if not keyed:
        return None
    return statistics.median(keyed)


def _fmt(value, figure: str = '') -> str:
    if value is None:
        return 'never' if figure in NEVER else '-'
    if isinstance(value, float) and math.isinf(value):
        return 'never'
    if isinstance(value, float):
        return f'{value:.3f}' if abs(value) < 10 else f'{value:.0f}'
    return str(value)


def summarize(paths: list[str]) -> int:
    groups: dict[str, list[dict]] = {}
    for path in paths:
        data = json.loads(Path(path).read_text())
        data['_path'] = path
        key = f"{data.get('label') or setting_label(data)}  [{data['steps']} steps budget]"
        groups.setdefault(key, []).append(data)
    for label, runs in sorted(groups.items()):
        runs.sort(key=lambda d: d['seed'])
        print(f'\n{label}  ({len(runs)} runs)')
        print(f"  {'seed':>8} " + ' '.join(f'{f:>18}' for f in FIGURES) + '  steps  complete')
        for d in runs:
            s = d['summary']
            print(f"  {d['seed']:>8} " + ' '.join(f'{_fmt(s.get(f), f):>18}' for f in FIGURES)
                  + f"  {s['steps_run']:>5}  {d.get('complete')}")
        medians = [_median([d['summary'].get(f) for d in runs]) for f in FIGURES]
        print(f"  {'median':>8} " + ' '.join(f'{_fmt(m):>18}' for m in medians))
    return 0


# --- main ------------------------------------------------------------------------------

def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == 'summarize':
        if len(argv) < 2:
            raise SystemExit('usage: sb3_compare.py summarize RESULTS.json ...')
        return summarize(argv[1:])
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--learner', choices=('sb3', 'ours'))
    parser.add_argument('--steps', type=int, default=60_000)
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--ours-set', action='append', default=[], metavar='KEY=VALUE',
                        help='override a PPOConfig field of ours (repeatable), e.g. '
                             'advantage_norm=minibatch, adam_eps=1e-5, initial_std=1.0')
    parser.add_argument('--sb3-max-grad-norm', type=float, default=0.5,
                        help="SB3's max_grad_norm (default its own 0.5; ours has none)")
    parser.add_argument('--out', type=Path, help='write the run as JSON here')
    parser.add_argument('--check', action='store_true',
                        help='assert the env equals run_episode, then exit (or train)')
    args = parser.parse_args(argv)
    if args.check:
        run_check()
        if args.learner is None:
            return 0
    if args.learner is None:
        parser.error('--learner is required (or --check, or summarize FILES)')
    overrides = ours_overrides(args.ours_set)
    if overrides and args.learner != 'ours':
        parser.error('--ours-set applies to --learner ours')
    header = dict(learner=args.learner, seed=args.seed, steps=args.steps,
                  table2=TABLE2, plateau_m=PLATEAU_M, past_curve_m=PAST_CURVE_M,
                  task=dict(agent='curla', stage=1, traffic=0, start_policy='lap_start',
                            eval=False, laps=3.0, encoder='segmentation (onnxruntime, '
                            '1 thread)', config='curla_trainer/config/curla.yaml'),
                  machine=machine_info(), command=' '.join(sys.argv))
    if args.learner == 'sb3':
        print(f'sb3: max_grad_norm {args.sb3_max_grad_norm:g} '
              f"({'SB3 default' if args.sb3_max_grad_norm == 0.5 else 'set'}; ours has none)",
              flush=True)
        data = train_sb3(args.steps, args.seed, args.sb3_max_grad_norm, args.out, header)
    else:
        print(f'ours: overrides {overrides or "none"}', flush=True)
        data = train_ours(args.steps, args.seed, overrides, args.out, header)
    print(json.dumps({'label': data['label'], **data['summary']}), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
