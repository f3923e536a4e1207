"""The online stepper: one call per lockstep step, shared by the agent node and in-process runs.

Protocol (one step k of an episode): the caller passes latent_k, measurements_k, reward_k
and done_k. reward_k belongs to the transition from step k-1 to step k; at step 0 the
reward belongs to nothing and a new episode starts. A done step returns no action. The
learner updates when a horizon of transitions is stored (before acting on step k, so the
action of step k already comes from the updated policy).

Episode ends: done means terminal, so the last transition is not bootstrapped (as the
reference code does). With `truncated=True` (a step cap, the run's budget, an abort, or
3 laps completed: the trainer's `Termination.bootstraps`) the last
transition is bootstrapped with gamma * V(s_k) instead. When a transition cannot be
completed (bad input, a skipped step, a reset without done, a mode switch) it is dropped
and the stored chain is cut there with the same bootstrap, so GAE never joins unrelated
steps; the next good step starts a fresh segment.
"""

import dataclasses
import enum
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from curla_agent.errors import CheckpointError, ConfigError
from curla_agent.ppo.checkpoint import load_checkpoint, save_checkpoint
from curla_agent.ppo.config import PPOConfig
from curla_agent.ppo.learner import PPOLearner
from curla_sim.configtools import coerce_fields, config_from_dict, parse_enum
from curla_sim.types import MEASUREMENT_NAMES, RANGE_M, RANGE_NAMES, V_MAX_KMH

POLICY_FORMAT = 'curla_agent.policy/1'
"""A shipped policy: the acting networks' weights (float16) and the settings they need."""
PRETRAINED_POLICY = Path(__file__).resolve().parent / 'weights' / 'pretrained_policy.pt'
"""The policy `--agent pretrained` names (docs/results/pretrained.md says how it was made)."""

_LOG = logging.getLogger('curla_agent.online')

EVAL_ACTIONS = ('expected', 'mean')
"""Evaluation actions: E[clip(a)] (ours, the default) or clip(mean) (the paper's greedy)."""

V_MAX_MPS = V_MAX_KMH / 3.6
"""v_max of the speed reward (eqs 7-8) in m/s: the speed measurement's scale."""
CLOSING_SCALE_MPS = 10.0
"""The range sensor's closing speed is fed to the policy over this, its gap over RANGE_M."""


class AgentMode(enum.Enum):
    """TRAIN samples actions and learns; EVAL acts with the mean and never learns."""

    TRAIN = 'train'
    EVAL = 'eval'


@dataclass(frozen=True)
class OnlineConfig:
    """How the online agent turns a step's inputs into a policy observation."""

    measurement_scale: tuple[float, ...] = (1.0, 1.0, 1.0 / V_MAX_MPS)
    """Multipliers for (steer, throttle, speed_mps): speed / v_max (eq 7) keeps inputs O(1);
    the reference feeds raw m/s (use 1.0 to match it)."""
    update_at_episode_end: bool = False
    """Also update on every done with a partial rollout, as the reference code does; ours
    updates every full horizon only, across episode boundaries (CleanRL / SB3 style)."""
    normalize_obs: bool = False
    """Normalise each observation feature by running estimates of its mean and variance
    over training steps, clipped to +-10 (SB3's VecNormalize; Andrychowicz et al. 2021).
    Not in the reference. The statistics are saved with the agent and frozen in evaluation."""

    def __post_init__(self):
        coerce_fields(self)


# PPOConfig fields that are agent parameters (fixed once the networks are built).
PPO_PARAMS = ('lr', 'horizon', 'batch_size', 'epochs', 'gamma', 'gae_lambda', 'clip_eps',
              'entropy_coef', 'value_coef', 'initial_std', 'z_dim', 'max_grad_norm',
              'action_distribution', 'eval_expected_action', 'seed', 'advantage_norm',
              'adam_eps', 'weight_init', 'mean_init_scale', 'bound_coef', 'lr_anneal_steps',
              'eval_ema', 'action_low', 'action_high', 'obs_stack', 'sde_sample_freq',
              'anchor_coef')


def agent_params_defaults() -> dict:
    """The learning parameters of the `curla_agent` section of curla.yaml, with defaults."""
    ppo, online = PPOConfig(), OnlineConfig()
    return {**{n: getattr(ppo, n) for n in PPO_PARAMS},
            'speed_scale': online.measurement_scale[2], 'normalize_obs': online.normalize_obs,
            'range_sensor': False}


def agent_configs(p: dict) -> tuple[PPOConfig, OnlineConfig]:
    """PPOConfig and OnlineConfig of an agent-parameter mapping.

    Missing keys take the defaults; other keys (the node's own: mode, checkpoint_dir, ...)
    are ignored, so a whole `curla_agent` params section can be passed.
    """
    p = {**agent_params_defaults(), **p}
    ranged = p['range_sensor']
    if not isinstance(ranged, bool):
        raise ConfigError(f'range_sensor must be true or false, got {ranged!r}')
    scale = (1.0, 1.0, float(p['speed_scale']))
    if ranged:  # the gap to the car ahead and the closing speed, after the three
        scale += (1.0 / RANGE_M, 1.0 / CLOSING_SCALE_MPS)
    ppo = PPOConfig(**{n: p[n] for n in PPO_PARAMS},
                    n_measurements=len(MEASUREMENT_NAMES) + len(RANGE_NAMES) * ranged)
    online = OnlineConfig(measurement_scale=scale, normalize_obs=bool(p['normalize_obs']))
    return ppo, online


class ObsNormalizer:
    """Running mean and variance of observations, and the normalisation by them.

    Chan et al.'s parallel update of (mean, var, count), started at count 1e-4 as SB3's
    RunningMeanStd; `normalize` gives (x - mean) / sqrt(var + 1e-8) clipped to +-clip.
    """

    def __init__(self, dim: int, clip: float = 10.0):
        self.mean = np.zeros(dim, np.float64)
        self.var = np.ones(dim, np.float64)
        self.count = 1e-4
        self.clip = float(clip)

    def update(self, x: np.ndarray) -> None:
        """Fold one observation into the estimates."""
        delta = np.asarray(x, np.float64) - self.mean
        total = self.count + 1.0
        self.mean = self.mean + delta / total
        self.var = (self.var * self.count + delta * delta * self.count / total) / total
        self.count = total

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """`x` normalised by the current estimates, float32."""
        z = (np.asarray(x, np.float64) - self.mean) / np.sqrt(self.var + 1e-8)
        return np.clip(z, -self.clip, self.clip).astype(np.float32)

    def copy(self) -> 'ObsNormalizer':
        """A frozen copy (an evaluation's)."""
        other = ObsNormalizer(len(self.mean), self.clip)
        other.load_state_dict(self.state_dict())
        return other

    def state_dict(self) -> dict:
        """Plain lists, for checkpoints and policy files."""
        return {'mean': self.mean.tolist(), 'var': self.var.tolist(), 'count': self.count,
                'clip': self.clip}

    def load_state_dict(self, state: dict) -> None:
        """Restore `state_dict()` output (its sizes must match)."""
        mean, var = np.asarray(state['mean'], np.float64), np.asarray(state['var'], np.float64)
        if mean.shape != self.mean.shape or var.shape != self.var.shape:
            raise CheckpointError(f'observation statistics of size {mean.shape[0]}; the '
                                  f'policy takes {self.mean.shape[0]} features')
        self.mean, self.var = mean, var
        self.count, self.clip = float(state['count']), float(state['clip'])


class StepOutcome(NamedTuple):
    """What one `OnlineAgent.on_step` did."""

    action: np.ndarray | None
    """The step's action; None on a done step, or while the worker is held (see
    `OnlineAgent`): its action then comes in a later outcome's `released`."""
    metrics: dict[str, float] | None
    """The update's metrics when this step completed a horizon, else None."""
    warning: str | None
    """Why input was rejected or a transition dropped (also logged), else None."""
    released: tuple[tuple[int, np.ndarray], ...] = ()
    """(worker, action) of held workers that the update of this call let go: each is the
    action of that worker's held step, to be sent with that step's stamp."""


class _Pending(NamedTuple):
    obs: np.ndarray
    raw_action: np.ndarray
    log_prob: float
    value: float


@dataclass
class _Worker:
    """The step-by-step state of one rollout worker (one lockstep loop)."""

    mode: AgentMode
    expected: bool | None = None
    """Evaluation action set at run time (set_mode); None = the policy's own."""
    pending: _Pending | None = None
    """The acted-on step whose reward has not come yet."""
    switched: bool = False
    """The mode changed while `pending` awaited its reward: the next step says whether it
    ended the episode (then it completes the transition) or not (then it is dropped)."""
    last_step: int | None = None
    last_action: np.ndarray | None = None
    bootstrap_obs: np.ndarray | None = None
    """The state after the last transition of a full stream (None if it ended an episode)."""
    held: np.ndarray | None = None
    """The observation of a step waiting for the update (its stream is full)."""
    held_since: float = 0.0
    snapshot: object | None = None
    """The frozen networks an evaluation acts with (several workers only)."""
    norm_snapshot: ObsNormalizer | None = None
    """The frozen observation statistics of that evaluation."""
    recent: list = field(default_factory=list)
    """The episode's last `obs_stack` observations, the newest first (`_stacked`)."""


class OnlineAgent:
    """Transition bookkeeping around a PPOLearner for step-by-step (lockstep) callers.

    One agent acts for `workers` lockstep loops and learns from all of them (SB3's
    `n_envs`): each worker's transitions go into its own stream of `horizon` transitions
    with its own GAE, and one update runs over every stream. A training worker whose
    stream is full is *held*: its step gets no action (`StepOutcome.action` is None) until
    every other training worker has filled its stream too; the update then runs and the
    held steps are acted on with the updated policy (`StepOutcome.released`), so every
    update learns from `workers * horizon` transitions of one policy, as with one worker.
    A worker in EVAL mode fills nothing, so the others do not wait for it; with several
    workers it acts with a snapshot of the networks taken when it entered EVAL, so an
    evaluation episode sees one policy while the others go on learning. A worker that
    stops stepping (a dead or remote loop) would hold the others for ever:
    `release_stalled` updates without it once a hold is older than a timeout. With one
    worker all of this reduces to the single-loop protocol above, step for step.
    """

    def __init__(self, ppo: PPOConfig | None = None, online: OnlineConfig | None = None,
                 mode: AgentMode = AgentMode.TRAIN, warn=None, workers: int = 1):
        if int(workers) < 1:
            raise ConfigError(f'workers must be >= 1, got {workers}')
        self.learner = PPOLearner(ppo, streams=int(workers))
        # Where warnings go: the `curla_agent.online` logger unless the caller (a node)
        # passes its own logger's warning function.
        self._warn = warn or _LOG.warning
        self.ppo = self.learner.config
        self.online = online or OnlineConfig()
        if len(self.online.measurement_scale) != self.ppo.n_measurements:
            raise ConfigError(
                f'measurement_scale needs {self.ppo.n_measurements} entries (one per '
                f'measurement), got {self.online.measurement_scale}'
            )
        if int(workers) > 1 and self.online.update_at_episode_end:
            raise ConfigError('update_at_episode_end needs one worker: with several, an '
                              "update waits for every worker's full horizon")
        self._scale = np.asarray(self.online.measurement_scale, np.float32)
        self._neutral = np.clip(np.zeros(self.ppo.action_dim, np.float32),
                                self.ppo.action_low, self.ppo.action_high).astype(np.float32)
        self.workers = [_Worker(parse_enum(AgentMode, mode)) for _ in range(int(workers))]
        self.obs_norm = ObsNormalizer(self.ppo.obs_dim) if self.online.normalize_obs else None
        """Running observation statistics (`OnlineConfig.normalize_obs`), else None."""
        self.n_episodes = 0
        self.n_dropped = 0
        self.policy_info: dict = {}
        """Where a loaded policy came from (a policy file's `info`)."""

    @property
    def mode(self) -> AgentMode:
        """Worker 0's mode (the only worker's, with one)."""
        return self.workers[0].mode

    # -- the step -------------------------------------------------------------------------

    def on_step(self, latent, measurements, reward: float | None, done: bool, step: int,
                truncated: bool = False, worker: int = 0, now: float | None = None
                ) -> StepOutcome:
        """Consume step `step` of `worker`: its action, metrics, warning, released actions.

        The action is None on a done step or while the worker is held; `released` holds the
        actions of held workers that this step's update let go. `now` (monotonic seconds,
        default: the clock) stamps a hold for `release_stalled`.
        Warnings are also logged.
        """
        outcome = self._step(self.workers[worker], int(worker), latent, measurements, reward,
                             bool(done), int(step), bool(truncated),
                             time.monotonic() if now is None else float(now))
        if outcome.warning:
            self._warn(outcome.warning)
        return outcome

    def _step(self, wk: _Worker, k: int, latent, measurements, reward, done, step, truncated,
              now) -> StepOutcome:
        obs, obs_problem = self._observation(latent, measurements)
        reward_ok = reward is not None and math.isfinite(float(reward))
        warning = None

        if step == wk.last_step and not done and wk.last_action is not None:
            return StepOutcome(wk.last_action, None,
                               f'step {step} repeated; resent its action, recorded nothing')
        if wk.switched:
            wk.switched = False
            if wk.pending is not None and not (done and wk.last_step is not None
                                               and step == wk.last_step + 1):
                self._drop_pending(wk, k)  # switched mid-episode: cut, as a switch always was
        if obs is not None:
            obs = self._stacked(wk, obs, step)
            if self.obs_norm is not None:
                obs = self._normalized(wk, obs)
        if wk.held is not None:
            # The held step was never answered: the loop moved on without it (a reset).
            warning = f'worker {k}: step {step} arrived while step {wk.last_step} was held'
            wk.held = None

        if step == 0:
            self.n_episodes += 1
            if wk.pending is not None:
                warning = f'a new episode started without a done after step {wk.last_step}'
                self._drop_pending(wk, k)
        elif wk.last_step is None or step != wk.last_step + 1:
            if wk.pending is not None:
                expected = None if wk.last_step is None else wk.last_step + 1
                warning = f'step {step} arrived, expected {expected}'
                self._drop_pending(wk, k)

        metrics, released = None, ()
        if wk.pending is not None and step > 0:
            if not reward_ok:
                warning = f'step {step}: reward missing or not finite ({reward!r})'
                self._drop_pending(wk, k)
            elif obs_problem and not (done and not truncated):
                warning = f'step {step}: {obs_problem}'
                self._drop_pending(wk, k)
            else:
                metrics, released = self._complete(wk, k, obs, float(reward), done, truncated)
        elif obs_problem:
            warning = f'step {step}: {obs_problem}'

        wk.last_step = step
        if done:
            wk.last_action = None
            return StepOutcome(None, metrics, warning, released)
        if obs_problem:
            # Keep the lockstep loop moving with a neutral action, but learn nothing from it.
            wk.last_action = self._neutral.copy()
            return StepOutcome(wk.last_action, metrics,
                               f'{warning}; sent a neutral action, recorded nothing', released)
        if wk.mode is AgentMode.TRAIN and self.learner.stream_full(k):
            wk.held, wk.held_since, wk.last_action = obs, now, None
            return StepOutcome(None, metrics, warning, released)
        return StepOutcome(self._act(wk, k, obs), metrics, warning, released)

    def _stacked(self, wk: _Worker, obs: np.ndarray, step: int) -> np.ndarray:
        """The policy input of this step: its observation and the episode's previous ones.

        With `obs_stack` k the newest k observations, newest first; step 0 fills the stack
        with itself, so an episode never sees the last one's. A step whose observation was
        rejected adds nothing (the next one stacks on the last good one).
        """
        k = self.ppo.obs_stack
        if k == 1:
            return obs
        wk.recent = [obs] * k if step == 0 or not wk.recent else [obs] + wk.recent[:k - 1]
        return np.concatenate(wk.recent)

    def _normalized(self, wk: _Worker, obs: np.ndarray) -> np.ndarray:
        """The policy input: training updates the statistics first; evaluation reads them."""
        if wk.mode is AgentMode.TRAIN:
            self.obs_norm.update(obs)
            return self.obs_norm.normalize(obs)
        return (wk.norm_snapshot or self.obs_norm).normalize(obs)

    def _act(self, wk: _Worker, k: int, obs: np.ndarray) -> np.ndarray:
        evaluation = wk.mode is AgentMode.EVAL
        act = self.learner.act(obs, deterministic=evaluation, expected=wk.expected,
                               model=wk.snapshot if evaluation else None, stream=k)
        if not evaluation:
            wk.pending = _Pending(obs, act.raw_action, act.log_prob, act.value)
        wk.last_action = act.action
        return act.action

    def _complete(self, wk: _Worker, k: int, obs, reward, done, truncated):
        pending = wk.pending
        wk.pending = None
        if done and truncated:
            reward += self.ppo.gamma * self.learner.value(obs)
        self.learner.add(pending.obs, pending.raw_action, pending.log_prob, pending.value,
                         reward, done, stream=k)
        if len(self.workers) == 1:
            if self.learner.ready() or (done and self.online.update_at_episode_end):
                return self.learner.update(None if done else obs), ()
            return None, ()
        if self.learner.stream_full(k):
            wk.bootstrap_obs = None if done else obs
        return self._update_if_ready()

    def _update_if_ready(self, force: bool = False):
        """Update once every training worker's stream is full; act on the held steps.

        `force` updates on whatever the streams hold. Returns (metrics or None, released).
        """
        training = [k for k, wk in enumerate(self.workers) if wk.mode is AgentMode.TRAIN]
        full = [self.learner.stream_full(k) for k in range(len(self.workers))]
        if not any(full) or not (force or all(full[k] for k in training)):
            return None, ()
        for k, wk in enumerate(self.workers):
            if wk.pending is not None and (wk.switched or (force and not full[k])):
                # a worker out of TRAIN whose done step is late, or (force) one the update
                # does not wait for: its partial stream ends there, bootstrapped
                self._drop_pending(wk, k)
        metrics = self.learner.update([wk.bootstrap_obs if full[k] else None
                                       for k, wk in enumerate(self.workers)])
        released = []
        for k, wk in enumerate(self.workers):
            wk.bootstrap_obs = None
            if wk.held is not None:
                obs, wk.held = wk.held, None
                released.append((k, self._act(wk, k, obs)))
        return metrics, tuple(released)

    def waiting_for(self) -> list[int]:
        """The training workers the update waits for: not held, their stream not full."""
        return [k for k, wk in enumerate(self.workers) if wk.mode is AgentMode.TRAIN
                and wk.held is None and not self.learner.stream_full(k)]

    @property
    def holds(self) -> bool:
        """Some worker is held for the update."""
        return any(wk.held is not None for wk in self.workers)

    def release_stalled(self, timeout_s: float, now: float | None = None) -> StepOutcome:
        """Update without the workers that keep the others held for over `timeout_s`.

        For a caller's timer: a held worker waits for every other training worker to fill
        its stream, and a loop that stopped (a dead node, a lost remote host) never will.
        Their partial streams join the update, cut at their last transition; the held
        steps are released. Returns the update's metrics and released actions, if any.
        """
        now = time.monotonic() if now is None else float(now)
        oldest = min((wk.held_since for wk in self.workers if wk.held is not None),
                     default=None)
        if oldest is None or now - oldest < timeout_s:
            return StepOutcome(None, None, None)
        warning = (f'updating without worker(s) {self.waiting_for()}: held workers waited '
                   f'{now - oldest:.1f} s for their steps')
        self._warn(warning)
        metrics, released = self._update_if_ready(force=True)
        return StepOutcome(None, metrics, warning, released)

    def _drop_pending(self, wk: _Worker, k: int) -> None:
        # The pending action's reward will never be known: the transition stored before it
        # ends at the pending state, so cut the chain there with V(pending state).
        self.learner.cut(wk.pending.value, stream=k)
        wk.pending = None
        self.n_dropped += 1

    def _observation(self, latent, measurements) -> tuple[np.ndarray | None, str | None]:
        latent = np.asarray(latent, np.float32).reshape(-1)
        measurements = np.asarray(measurements, np.float32).reshape(-1)
        if latent.shape[0] != self.ppo.z_dim or measurements.shape[0] != self.ppo.n_measurements:
            return None, (f'latent has {latent.shape[0]} values and measurements '
                          f'{measurements.shape[0]}; expected {self.ppo.z_dim} and '
                          f'{self.ppo.n_measurements}')
        if not (np.isfinite(latent).all() and np.isfinite(measurements).all()):
            return None, 'latent or measurements contain NaN or inf'
        return np.concatenate([latent, measurements * self._scale]), None

    # -- mode and persistence -------------------------------------------------------------

    def set_mode(self, mode: AgentMode | str, eval_action: str | None = None,
                 worker: int = 0, new_snapshot: bool = False) -> StepOutcome:
        """Switch a worker TRAIN / EVAL; its unfinished transition waits for the next step.

        That transition is completed if the worker's next step is the done step that ends
        it, else dropped (the chain cut), as a switch mid-episode. Between episodes the
        trainer switches the mode as soon as the episode has ended, and over the graph the
        done step may reach the agent after the switch (its latent comes from the encoder,
        the switch from the trainer): that transition is learned from all the same, as
        in-process, where the done step always comes first.

        `eval_action` says how EVAL acts until the next `set_mode`: 'expected' (E[clip(a)])
        or 'mean' (clip(mean), the paper's greedy action); None or '' = the policy's own
        `eval_expected_action`. It changes nothing a checkpoint or policy file holds.
        With several workers a worker entering EVAL acts with a snapshot of the networks
        as they are now, and the others no longer wait for its stream; a worker leaving
        TRAIN may so complete an update, whose metrics and released actions are returned.
        A worker already in EVAL keeps its snapshot unless `new_snapshot` (the first
        episode of an evaluation round: the round evaluates the policy of its start).
        """
        mode = parse_enum(AgentMode, mode)
        if eval_action not in EVAL_ACTIONS + ('', None):
            valid = ', '.join(repr(a) for a in EVAL_ACTIONS)
            raise ConfigError(f'unknown evaluation action {eval_action!r}; valid: {valid}')
        wk = self.workers[worker]
        if mode is not wk.mode and wk.pending is not None:
            wk.switched = True  # _step completes or drops it
        if wk.held is not None:
            self._warn(f'worker {worker}: mode set while a step was held; it gets no action')
            wk.held = None
        if mode is AgentMode.EVAL and len(self.workers) > 1 and (
                wk.mode is not mode or wk.snapshot is None or new_snapshot):
            wk.snapshot = self.learner.snapshot()
            wk.norm_snapshot = self.obs_norm.copy() if self.obs_norm is not None else None
        elif mode is AgentMode.TRAIN:
            wk.snapshot = wk.norm_snapshot = None
        wk.mode = mode
        wk.expected = None if not eval_action else eval_action == 'expected'
        if len(self.workers) == 1:
            return StepOutcome(None, None, None)
        metrics, released = self._update_if_ready()
        return StepOutcome(None, metrics, None, released)

    def set_stage(self, stage: int) -> bool:
        """The curriculum stage of the episode about to start; True if it anchored now.

        From stage 2 on, with `anchor_coef` > 0 and no anchor yet (one a checkpoint held
        is kept), the policy is anchored to what evaluation acts with now: stage 1's.
        """
        learner = self.learner
        if int(stage) < 2 or self.ppo.anchor_coef <= 0.0 or learner.anchor_model is not None:
            return False
        learner.set_anchor()
        _LOG.info('stage %d: the policy is anchored to the one stage 1 ended with '
                  '(anchor_coef %g)', int(stage), self.ppo.anchor_coef)
        return True

    @property
    def eval_action(self) -> str:
        """How worker 0's EVAL acts now: 'expected' (E[clip(a)]) or 'mean' (clip(mean))."""
        return self.eval_action_of(0)

    def eval_action_of(self, worker: int) -> str:
        """How a worker's EVAL acts now: 'expected' (E[clip(a)]) or 'mean' (clip(mean))."""
        chosen = self.workers[worker].expected
        expected = self.ppo.eval_expected_action if chosen is None else chosen
        return 'expected' if expected else 'mean'

    def save(self, path: str | os.PathLike):
        """Checkpoint the learner plus this agent's counters (atomic write).

        The unfinished rollouts are kept when this is a moment to resume from exactly:
        no worker holds a transition awaiting its reward or a state awaiting an update,
        and every stream's last transition ends an episode (or the stream is empty). That
        is a checkpoint at the end of an episode of a single worker, which the trainer's
        resume starts again from. With several workers the others' episodes in flight are
        lost to a resume, and so is every rollout.
        """
        extra = {'n_episodes': self.n_episodes, 'n_dropped': self.n_dropped,
                 'online': dataclasses.asdict(self.online)}
        if self.obs_norm is not None:
            extra['obs_norm'] = self.obs_norm.state_dict()
        at_rest = (all(wk.pending is None and wk.held is None for wk in self.workers)
                   and all(buf.at_episode_end() for buf in self.learner.buffers))
        return self.learner.save(path, extra=extra, rollouts=at_rest)

    @classmethod
    def from_file(cls, path: str | os.PathLike, mode: AgentMode = AgentMode.EVAL,
                  warn=None, workers: int = 1, **ppo_overrides) -> 'OnlineAgent':
        """An agent built from a checkpoint or a shipped policy file, with its weights.

        The file's own PPO and observation settings build the networks (a checkpoint of
        `save`, or a policy file of `export_policy`); `ppo_overrides` replaces settings
        that do not shape them, e.g. `eval_expected_action`. The optimizer state of a
        checkpoint is not needed to act and is not loaded.
        """
        state = read_policy(path)
        # The file's weights are the evaluated policy already (the average, with eval_ema).
        ppo_overrides = {'eval_ema': 0.0, **ppo_overrides}
        ppo = dataclasses.replace(config_from_dict(PPOConfig, state['config']), **ppo_overrides)
        online = config_from_dict(OnlineConfig, state.get('online') or {})
        agent = cls(ppo, online, mode, warn=warn, workers=workers)
        try:
            agent.learner.model.load_state_dict(
                {k: v.float() for k, v in state['model'].items()})
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f'{path}: weights do not fit the networks: {exc}') from None
        if agent.obs_norm is not None:
            if 'obs_norm' not in state:
                raise CheckpointError(f'{path}: normalises observations but holds no '
                                      'observation statistics')
            agent.obs_norm.load_state_dict(state['obs_norm'])
        agent.policy_info = dict(state.get('info', {}))
        return agent

    def load(self, path: str | os.PathLike) -> None:
        """Restore a checkpoint, with its unfinished rollouts if it kept them (`save`)."""
        extra = self.learner.load(path)
        self.n_episodes = int(extra.get('n_episodes', 0))
        self.n_dropped = int(extra.get('n_dropped', 0))
        if self.obs_norm is not None:
            if 'obs_norm' not in extra:
                raise CheckpointError(f'{path}: holds no observation statistics, and this '
                                      'agent normalises observations')
            self.obs_norm.load_state_dict(extra['obs_norm'])
        self.workers = [_Worker(wk.mode, wk.expected) for wk in self.workers]


def read_policy(path: str | os.PathLike) -> dict:
    """The acting part of a checkpoint or policy file: config, online, model, info.

    `model` is the weights evaluation acts with: the moving average of a checkpoint trained
    with `eval_ema`, else its networks.

    With `obs_norm` too (the observation statistics) when the agent normalises observations.
    """
    state = load_checkpoint(path)
    fmt = state.get('format') if isinstance(state, dict) else None
    if fmt == POLICY_FORMAT:
        return state
    if fmt == 'curla_agent.ppo/1':
        extra = state.get('extra', {})
        # With eval_ema the average of the weights is what evaluation acts with.
        policy = {'format': fmt, 'config': state['config'],
                  'model': state.get('eval_model', state['model']),
                  'online': extra.get('online', {}),
                  'info': {'source': str(path), 'n_updates': int(state.get('n_updates', 0)),
                           'n_transitions': int(state.get('n_transitions', 0))}}
        if 'obs_norm' in extra:
            policy['obs_norm'] = extra['obs_norm']
        return policy
    raise CheckpointError(f'{path}: not a curla agent checkpoint or policy file (format '
                          f"{fmt!r}; expected {POLICY_FORMAT!r} or 'curla_agent.ppo/1')")


def export_policy(checkpoint: str | os.PathLike, out: str | os.PathLike,
                  info: dict | None = None):
    """Write the acting part of a checkpoint as a small float16 policy file (atomic).

    Keeps the networks and the settings that build them; drops the optimizer, the random
    generator and the counters a resumed run would need. `info` is stored as given
    (provenance: run, steps, evaluation figures).
    """
    import torch

    state = read_policy(checkpoint)
    policy = {
        'format': POLICY_FORMAT, 'config': state['config'], 'online': state['online'],
        'model': {k: v.to(torch.float16) if v.is_floating_point() else v
                  for k, v in state['model'].items()},
        'info': {**state['info'], **(info or {})},
    }
    if 'obs_norm' in state:
        policy['obs_norm'] = state['obs_norm']
    return save_checkpoint(out, policy)
