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
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from curla_agent.errors import CheckpointError, ConfigError
from curla_agent.ppo.checkpoint import load_checkpoint, save_checkpoint
from curla_agent.ppo.config import PPOConfig
from curla_agent.ppo.learner import PPOLearner
from curla_sim.configtools import coerce_fields, config_from_dict, parse_enum
from curla_sim.types import V_MAX_KMH

POLICY_FORMAT = 'curla_agent.policy/1'
"""A shipped policy: the acting networks' weights (float16) and the settings they need."""
PRETRAINED_POLICY = Path(__file__).resolve().parent / 'weights' / 'pretrained_policy.pt'
"""The policy `--agent pretrained` names (docs/results/pretrained.md says how it was made)."""

_LOG = logging.getLogger('curla_agent.online')

EVAL_ACTIONS = ('expected', 'mean')
"""Evaluation actions: E[clip(a)] (ours, the default) or clip(mean) (the paper's greedy)."""

V_MAX_MPS = V_MAX_KMH / 3.6
"""v_max of the speed reward (eqs 7-8) in m/s: the speed measurement's scale."""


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

    def __post_init__(self):
        coerce_fields(self)


# PPOConfig fields that are agent parameters (fixed once the networks are built).
PPO_PARAMS = ('lr', 'horizon', 'batch_size', 'epochs', 'gamma', 'gae_lambda', 'clip_eps',
              'entropy_coef', 'value_coef', 'initial_std', 'z_dim', 'max_grad_norm',
              'action_distribution', 'eval_expected_action', 'seed', 'advantage_norm',
              'adam_eps', 'weight_init', 'mean_init_scale')


def agent_params_defaults() -> dict:
    """The learning parameters of the `curla_agent` section of curla.yaml, with defaults."""
    ppo, online = PPOConfig(), OnlineConfig()
    return {**{n: getattr(ppo, n) for n in PPO_PARAMS},
            'speed_scale': online.measurement_scale[2]}


def agent_configs(p: dict) -> tuple[PPOConfig, OnlineConfig]:
    """PPOConfig and OnlineConfig of an agent-parameter mapping.

    Missing keys take the defaults; other keys (the node's own: mode, checkpoint_dir, ...)
    are ignored, so a whole `curla_agent` params section can be passed.
    """
    p = {**agent_params_defaults(), **p}
    ppo = PPOConfig(**{n: p[n] for n in PPO_PARAMS})
    online = OnlineConfig(measurement_scale=(1.0, 1.0, float(p['speed_scale'])))
    return ppo, online


class StepOutcome(NamedTuple):
    """What one `OnlineAgent.on_step` did."""

    action: np.ndarray | None
    """The step's action; None on a done step."""
    metrics: dict[str, float] | None
    """The update's metrics when this step completed a horizon, else None."""
    warning: str | None
    """Why input was rejected or a transition dropped (also logged), else None."""


class _Pending(NamedTuple):
    obs: np.ndarray
    raw_action: np.ndarray
    log_prob: float
    value: float


class OnlineAgent:
    """Transition bookkeeping around a PPOLearner for a step-by-step (lockstep) caller."""

    def __init__(self, ppo: PPOConfig | None = None, online: OnlineConfig | None = None,
                 mode: AgentMode = AgentMode.TRAIN, warn=None):
        self.learner = PPOLearner(ppo)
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
        self._scale = np.asarray(self.online.measurement_scale, np.float32)
        self._neutral = np.clip(np.zeros(self.ppo.action_dim, np.float32),
                                self.ppo.action_low, self.ppo.action_high).astype(np.float32)
        self.mode = mode
        self._expected: bool | None = None  # evaluation action set at run time (set_mode)
        self.n_episodes = 0
        self.n_dropped = 0
        self._pending: _Pending | None = None
        self._last_step: int | None = None
        self._last_action: np.ndarray | None = None
        self.policy_info: dict = {}
        """Where a loaded policy came from (a policy file's `info`)."""

    # -- the step -------------------------------------------------------------------------

    def on_step(self, latent, measurements, reward: float | None, done: bool, step: int,
                truncated: bool = False) -> StepOutcome:
        """Consume step `step`: its action (None on a done step), metrics, warning.

        Warnings are also logged.
        """
        outcome = self._step(latent, measurements, reward, bool(done), int(step),
                             bool(truncated))
        if outcome.warning:
            self._warn(outcome.warning)
        return outcome

    def _step(self, latent, measurements, reward, done, step, truncated) -> StepOutcome:
        obs, obs_problem = self._observation(latent, measurements)
        reward_ok = reward is not None and math.isfinite(float(reward))
        warning = None

        if step == self._last_step and not done and self._last_action is not None:
            return StepOutcome(self._last_action, None,
                               f'step {step} repeated; resent its action, recorded nothing')

        if step == 0:
            self.n_episodes += 1
            if self._pending is not None:
                warning = f'a new episode started without a done after step {self._last_step}'
                self._drop_pending()
        elif self._last_step is None or step != self._last_step + 1:
            if self._pending is not None:
                expected = None if self._last_step is None else self._last_step + 1
                warning = f'step {step} arrived, expected {expected}'
                self._drop_pending()

        metrics = None
        if self._pending is not None and step > 0:
            if not reward_ok:
                warning = f'step {step}: reward missing or not finite ({reward!r})'
                self._drop_pending()
            elif obs_problem and not (done and not truncated):
                warning = f'step {step}: {obs_problem}'
                self._drop_pending()
            else:
                metrics = self._complete(obs, float(reward), done, truncated)
        elif obs_problem:
            warning = f'step {step}: {obs_problem}'

        self._last_step = step
        if done:
            self._last_action = None
            return StepOutcome(None, metrics, warning)
        if obs_problem:
            # Keep the lockstep loop moving with a neutral action, but learn nothing from it.
            self._last_action = self._neutral.copy()
            return StepOutcome(self._last_action, metrics,
                               f'{warning}; sent a neutral action, recorded nothing')
        act = self.learner.act(obs, deterministic=self.mode is AgentMode.EVAL,
                               expected=self._expected)
        if self.mode is AgentMode.TRAIN:
            self._pending = _Pending(obs, act.raw_action, act.log_prob, act.value)
        self._last_action = act.action
        return StepOutcome(act.action, metrics, warning)

    def _complete(self, obs, reward, done, truncated) -> dict[str, float] | None:
        pending = self._pending
        self._pending = None
        if done and truncated:
            reward += self.ppo.gamma * self.learner.value(obs)
        self.learner.add(pending.obs, pending.raw_action, pending.log_prob, pending.value,
                         reward, done)
        if self.learner.ready() or (done and self.online.update_at_episode_end):
            return self.learner.update(None if done else obs)
        return None

    def _drop_pending(self) -> None:
        # The pending action's reward will never be known: the transition stored before it
        # ends at the pending state, so cut the chain there with V(pending state).
        self.learner.cut(self._pending.value)
        self._pending = None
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

    def set_mode(self, mode: AgentMode | str, eval_action: str | None = None) -> None:
        """Switch TRAIN / EVAL; an unfinished transition is dropped (its chain is cut).

        `eval_action` says how EVAL acts until the next `set_mode`: 'expected' (E[clip(a)])
        or 'mean' (clip(mean), the paper's greedy action); None or '' = the policy's own
        `eval_expected_action`. It changes nothing a checkpoint or policy file holds.
        """
        mode = parse_enum(AgentMode, mode)
        if eval_action not in EVAL_ACTIONS + ('', None):
            valid = ', '.join(repr(a) for a in EVAL_ACTIONS)
            raise ConfigError(f'unknown evaluation action {eval_action!r}; valid: {valid}')
        if mode is not self.mode and self._pending is not None:
            self._drop_pending()
        self.mode = mode
        self._expected = None if not eval_action else eval_action == 'expected'

    @property
    def eval_action(self) -> str:
        """How EVAL acts now: 'expected' (E[clip(a)]) or 'mean' (clip(mean))."""
        expected = self.ppo.eval_expected_action if self._expected is None else self._expected
        return 'expected' if expected else 'mean'

    def save(self, path: str | os.PathLike):
        """Checkpoint the learner plus this agent's counters (atomic write)."""
        return self.learner.save(path, extra={'n_episodes': self.n_episodes,
                                              'n_dropped': self.n_dropped,
                                              'online': dataclasses.asdict(self.online)})

    @classmethod
    def from_file(cls, path: str | os.PathLike, mode: AgentMode = AgentMode.EVAL,
                  warn=None, **ppo_overrides) -> 'OnlineAgent':
        """An agent built from a checkpoint or a shipped policy file, with its weights.

        The file's own PPO and observation settings build the networks (a checkpoint of
        `save`, or a policy file of `export_policy`); `ppo_overrides` replaces settings
        that do not shape them, e.g. `eval_expected_action`. The optimizer state of a
        checkpoint is not needed to act and is not loaded.
        """
        state = read_policy(path)
        ppo = dataclasses.replace(config_from_dict(PPOConfig, state['config']), **ppo_overrides)
        online = config_from_dict(OnlineConfig, state.get('online') or {})
        agent = cls(ppo, online, mode, warn=warn)
        try:
            agent.learner.model.load_state_dict(
                {k: v.float() for k, v in state['model'].items()})
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f'{path}: weights do not fit the networks: {exc}') from None
        agent.policy_info = dict(state.get('info', {}))
        return agent

    def load(self, path: str | os.PathLike) -> None:
        """Restore a checkpoint; the unfinished rollout and transition are discarded."""
        extra = self.learner.load(path)
        self.n_episodes = int(extra.get('n_episodes', 0))
        self.n_dropped = int(extra.get('n_dropped', 0))
        self._pending = None
        self._last_step = None
        self._last_action = None


def read_policy(path: str | os.PathLike) -> dict:
    """The acting part of a checkpoint or policy file: config, online, model, info."""
    state = load_checkpoint(path)
    fmt = state.get('format') if isinstance(state, dict) else None
    if fmt == POLICY_FORMAT:
        return state
    if fmt == 'curla_agent.ppo/1':
        extra = state.get('extra', {})
        return {'format': fmt, 'config': state['config'], 'model': state['model'],
                'online': extra.get('online', {}),
                'info': {'source': str(path), 'n_updates': int(state.get('n_updates', 0)),
                         'n_transitions': int(state.get('n_transitions', 0))}}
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
    return save_checkpoint(out, policy)
