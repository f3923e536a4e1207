"""The PPO learner with a push API: `add`, `ready`, `update`. It never steps an env."""

import copy
import math
import os
from typing import NamedTuple

import numpy as np
import torch

from curla_agent.errors import CheckpointError, CurlaAgentError
from curla_agent.ppo.buffer import RolloutBuffer, compute_gae
from curla_agent.ppo.checkpoint import load_checkpoint, save_checkpoint
from curla_agent.ppo.config import PPOConfig
from curla_agent.ppo.policy import BETA_EPS, HALF_LOG_2PI, ActorCritic, sample_beta
from curla_agent.ppo.update import Rollout, ppo_update
from curla_sim.configtools import config_to_dict
from curla_sim.types import Control

# Config fields a checkpoint must agree on to be loaded: the tensor shapes, and what the
# mean head's output means. Checkpoints from before a field existed count as its default.
_MATCH_FIELDS = ('z_dim', 'n_measurements', 'obs_stack', 'action_low', 'action_high',
                 'pi_hidden', 'vf_hidden', 'action_distribution')
_MATCH_DEFAULTS = {'action_distribution': 'clipped', 'obs_stack': 1}


class Act(NamedTuple):
    """One action decision for one observation."""

    action: np.ndarray
    """What the env gets: the sample (or the evaluation action) in the action box."""
    raw_action: np.ndarray
    """The sample that log_prob refers to, stored in the rollout: the Gaussian one
    (unclipped, pre-tanh when squashed), or the Beta one in [BETA_EPS, 1 - BETA_EPS]."""
    log_prob: float
    """log pi(raw_action | obs) under the acting policy."""
    value: float
    """V(obs) under the acting value function."""


def explained_variance(values: np.ndarray, returns: np.ndarray) -> float:
    """1 - Var(returns - values) / Var(returns); NaN when the returns are constant."""
    var_returns = float(np.var(returns))
    if var_returns == 0.0:
        return float('nan')
    return 1.0 - float(np.var(returns - values)) / var_returns


def expected_clipped_action(mean, std, low, high):
    """E[clip(a, low, high)] for a ~ N(mean, std), elementwise (torch tensors).

    With a = (low - mean) / std and b = (high - mean) / std:
    low * Phi(a) + high * (1 - Phi(b)) + mean * (Phi(b) - Phi(a)) + std * (phi(a) - phi(b)).
    """
    normal = torch.distributions.Normal(0.0, 1.0)
    a, b = (low - mean) / std, (high - mean) / std
    cdf_a, cdf_b = normal.cdf(a), normal.cdf(b)
    pdf_a, pdf_b = normal.log_prob(a).exp(), normal.log_prob(b).exp()
    return low * cdf_a + high * (1 - cdf_b) + mean * (cdf_b - cdf_a) + std * (pdf_a - pdf_b)


class PPOLearner:
    """Acts, stores transitions pushed to it, and runs a PPO-Clip update every horizon."""

    def __init__(self, config: PPOConfig | None = None, streams: int = 1):
        """A learner for `streams` transition streams (rollout workers) and one policy.

        Each stream gets its own rollout of `horizon` transitions and its own GAE; an update
        runs over all of them (`streams * horizon` transitions, minibatches of `batch_size`),
        as SB3's `n_envs`.
        """
        if int(streams) < 1:
            raise CurlaAgentError(f'streams must be >= 1, got {streams}')
        self.config = config or PPOConfig()
        self.generator = torch.Generator().manual_seed(self.config.seed)
        self.model = ActorCritic(self.config, self.generator)
        self.eval_model: ActorCritic | None = None
        """The moving average of `model`'s weights that evaluation acts with (`eval_ema`),
        else None."""
        if self.config.eval_ema > 0.0:
            self.eval_model = self._frozen(self.model)
        self.anchor_model: ActorCritic | None = None
        """The frozen policy the loss's `anchor_coef` term pulls toward (`set_anchor`, or a
        checkpoint's), else None."""
        self.anchor_actions = self.config.action_dim
        """The action components the anchor term holds (the first ones)."""
        self.trained_actions = self.config.action_dim
        """The action components the policy has learned: fewer after `load` of a checkpoint
        with fewer (`widen_policy_state`); what `set_anchor` holds by default."""
        self.model_box = (self.model.action_center.clone(),
                          self.model.action_half_range.clone())
        """The configured box's (center, half range): what a loaded checkpoint's is reset to."""
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=self.config.lr,
                                          eps=self.config.adam_eps, fused=True)
        self.buffers = [RolloutBuffer(self.config.horizon, self.config.obs_dim,
                                      self.config.action_dim) for _ in range(int(streams))]
        self.n_updates = 0
        self.n_transitions = 0
        self._low_t = torch.tensor(self.config.action_low, dtype=torch.float32)
        self._acting_low_t = torch.tensor(Control.acting_low(self.config.action_low),
                                          dtype=torch.float32)
        """Evaluation's lower edges: a brake's expectation is over what brakes."""
        self._high_t = torch.tensor(self.config.action_high, dtype=torch.float32)
        self._low = self._low_t.numpy()
        self._width = (self._high_t - self._low_t).numpy()
        self._sde_noise: list[torch.Tensor | None] = []
        """gSDE: each stream's noise matrix theta (None: draw one at its next sample)."""
        self._sde_age: list[int] = []
        """gSDE: samples each stream has taken with its matrix."""
        self._new_sde_draws()

    # -- acting ---------------------------------------------------------------------------

    def act(self, obs: np.ndarray, deterministic: bool = False,
            expected: bool | None = None, model: ActorCritic | None = None,
            stream: int = 0) -> Act:
        """Sample a raw action ~ pi(. | obs), or take the evaluation action, for one obs.

        `expected` picks the evaluation action for this call: E[clip(a)] (True) or
        clip(mean) (False); None = `config.eval_expected_action`. It changes nothing a
        checkpoint holds, and nothing for the squashed distribution (tanh(mean) either way)
        or the Beta (its box-mapped mean is E[a]). `model` acts in place of the learner's
        own networks for a deterministic action (a `snapshot()` of them, so an evaluation
        sees one fixed policy while others learn). `stream` is the rollout worker a sample
        is for: with gSDE each has its own noise matrix.
        """
        if model is not None and not deterministic:
            raise CurlaAgentError('act(model=...) takes deterministic actions only')
        model = model or (self.eval_model if deterministic and self.eval_model is not None
                          else self.model)
        with torch.inference_mode():
            x = torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)
            value = float(model.value(x)[0])
            if model.beta:
                return self._act_beta(x, value, deterministic, model)
            hidden = model.pi_body(x)
            mean = model.mean_of(hidden)[0]
            if deterministic:
                raw, log_prob = mean, float('nan')
                action = self._eval_action(mean, expected, model, hidden)
            else:
                if model.sde:
                    std = model.sde_std(hidden)[0]
                    raw = mean + (hidden @ self._sde_matrix(stream))[0]
                    noise = (raw - mean) / std
                    log_std = std.log()
                else:
                    noise = torch.randn(mean.shape, generator=self.generator)
                    log_std = model.log_std
                    raw = torch.addcmul(mean, log_std.exp(), noise)
                # log N(raw; mean, std) with noise = (raw - mean) / std
                log_prob = float((-0.5 * noise * noise - log_std).sum()) - HALF_LOG_2PI * len(
                    noise)
                action = (model.to_box(raw) if model.squashed
                          else torch.clamp(raw, self._low_t, self._high_t))
            return Act(action.numpy().astype(np.float32), raw.numpy().astype(np.float32),
                       log_prob, value)

    def _act_beta(self, x: torch.Tensor, value: float, deterministic: bool,
                  model: ActorCritic) -> Act:
        """`act` of the Beta policy: x ~ Beta(alpha, beta), the env gets low + x (high - low)."""
        alpha, beta = (c[0] for c in model.concentrations(x))
        if deterministic:
            raw = alpha / (alpha + beta)
            return Act(self._eval_action(raw, None, model).numpy().astype(np.float32),
                       raw.numpy().astype(np.float32), float('nan'), value)
        a, b = alpha.tolist(), beta.tolist()
        raw = np.clip(sample_beta(a, b, self.generator), BETA_EPS, 1.0 - BETA_EPS).astype(
            np.float32)
        # log Beta(raw; a, b) of the stored float32 raw: the density ppo_loss differentiates
        # (torch.distributions.Beta; equal to float rounding, tested), in Python floats:
        # torch's Beta took 67 us for these 2 values, this 3 us
        log_prob = sum((ai - 1.0) * math.log(xi) + (bi - 1.0) * math.log1p(-xi)
                       + math.lgamma(ai + bi) - math.lgamma(ai) - math.lgamma(bi)
                       for ai, bi, xi in zip(a, b, raw.tolist(), strict=True))
        return Act(self._low + raw * self._width, raw, log_prob, value)

    def _new_sde_draws(self) -> None:
        """gSDE: every stream draws a new matrix at its next sample."""
        self._sde_noise, self._sde_age = [None] * self.streams, [0] * self.streams

    def _sde_matrix(self, stream: int) -> torch.Tensor:
        """gSDE: `stream`'s noise matrix for its next sample, drawn anew when it is due."""
        if self._sde_noise[stream] is None or self._sde_age[stream] >= self.config.sde_sample_freq:
            with torch.no_grad():
                sigma = self.model.log_std.exp()
                self._sde_noise[stream] = sigma * torch.randn(sigma.shape,
                                                              generator=self.generator)
            self._sde_age[stream] = 0
        self._sde_age[stream] += 1
        return self._sde_noise[stream]

    def _eval_action(self, mean: torch.Tensor, expected: bool | None,
                     model: ActorCritic, hidden: torch.Tensor | None = None) -> torch.Tensor:
        """The deterministic action for the mean over raw actions (see PPOConfig).

        `hidden` is the policy body's last layer for the state (gSDE's spread needs it).
        """
        if model.beta:
            return model.from_unit(mean)  # E[a] exactly: 'expected' and 'mean' agree
        if model.squashed:
            return model.to_box(mean)  # tanh(mu): the median of the sampled actions
        if expected is None:
            expected = self.config.eval_expected_action
        if expected:
            std = model.sde_std(hidden)[0] if model.sde else model.log_std.exp()
            # E[clip(a)] of what the command reads: for a brake (its positive part) the
            # average braking of the training samples, not its clipped mean's sign
            return expected_clipped_action(mean, std, self._acting_low_t, self._high_t)
        return torch.clamp(mean, self._low_t, self._high_t)

    def snapshot(self) -> ActorCritic:
        """A frozen copy of the networks evaluation acts with now (for `act(model=...)`)."""
        return self._frozen(self.eval_model if self.eval_model is not None else self.model)

    @staticmethod
    def _frozen(model: ActorCritic) -> ActorCritic:
        frozen = copy.deepcopy(model)
        frozen.requires_grad_(False)
        return frozen

    def set_anchor(self, actions: int | None = None) -> None:
        """Anchor the policy (`anchor_coef`) to the one evaluation acts with now.

        `actions`: the anchor holds the first that many action components (default the
        learned ones, `trained_actions`: not a brake that `widen_policy_state` added).
        """
        self.anchor_model = self.snapshot()
        self.anchor_actions = self.trained_actions if actions is None else int(actions)

    def _average(self) -> None:
        """Move the average: ema <- eval_ema * ema + (1 - eval_ema) * weights, each tensor."""
        keep = self.config.eval_ema
        with torch.no_grad():
            learned = self.model.state_dict()
            for name, avg in self.eval_model.state_dict().items():
                if avg.is_floating_point():
                    avg.mul_(keep).add_(learned[name], alpha=1.0 - keep)
                else:
                    avg.copy_(learned[name])

    def value(self, obs: np.ndarray) -> float:
        """V(obs) under the current value function."""
        with torch.inference_mode():
            return float(self.model.value(torch.as_tensor(obs, dtype=torch.float32)[None])[0])

    # -- push API -------------------------------------------------------------------------

    @property
    def streams(self) -> int:
        """Number of transition streams (rollout workers)."""
        return len(self.buffers)

    @property
    def buffer(self) -> RolloutBuffer:
        """The rollout of stream 0 (the only one with a single stream)."""
        return self.buffers[0]

    def add(self, obs, raw_action, log_prob: float, value: float, reward: float,
            done: bool, stream: int = 0) -> None:
        """Store transition (s_t, a_t, log pi(a_t|s_t), V(s_t), r_{t+1}, done_{t+1})."""
        self.buffers[stream].add(obs, raw_action, log_prob, value, reward, done)
        self.n_transitions += 1

    def cut(self, bootstrap_value: float, stream: int = 0) -> bool:
        """Truncate the chain after the last stored transition (see RolloutBuffer.cut)."""
        return self.buffers[stream].cut(bootstrap_value, self.config.gamma)

    def stream_full(self, stream: int = 0) -> bool:
        """True when that stream holds its full horizon (it waits for the update)."""
        return self.buffers[stream].full()

    def ready(self) -> bool:
        """True when every stream holds a full horizon of transitions."""
        return all(buf.full() for buf in self.buffers)

    def update(self, last_obs=None) -> dict[str, float]:
        """Run one PPO update over the stored rollouts, clear them, return the metrics.

        `last_obs` is the state after each stream's last transition, bootstrapped with its
        value unless that transition ended its episode (then it may be None): one
        observation with a single stream, a sequence of one per stream (items may be None)
        with several. GAE runs per stream; the update sees the streams one after another.
        """
        if self.streams == 1:
            last_obs = [last_obs]
        elif last_obs is None:
            last_obs = [None] * self.streams
        if len(last_obs) != self.streams:
            raise CurlaAgentError(f'update() needs one last_obs per stream ({self.streams}), '
                                  f'got {len(last_obs)}')
        filled = [(k, buf, obs)
                  for k, (buf, obs) in enumerate(zip(self.buffers, last_obs, strict=True))
                  if len(buf)]
        if not filled:
            raise CurlaAgentError('update() needs at least one transition; add() some first')
        gae = [self._stream_gae(k, buf, obs) for k, buf, obs in filled]

        def stored(name: str) -> np.ndarray:
            """One buffer field over every filled stream, stream after stream (a copy)."""
            return np.concatenate([getattr(buf, name)[:len(buf)] for _, buf, _ in filled])

        values = stored('values').astype(np.float64)
        advantages = np.concatenate([adv for adv, _ in gae])
        returns = np.concatenate([ret for _, ret in gae])
        rewards = stored('rewards')
        rollout = Rollout(
            obs=torch.from_numpy(stored('obs')),
            actions=torch.from_numpy(stored('actions')),
            log_probs=torch.from_numpy(stored('log_probs')),
            advantages=torch.from_numpy(advantages.astype(np.float32)),
            returns=torch.from_numpy(returns.astype(np.float32)),
        )
        lr = learning_rate(self.config, self.n_transitions)
        for group in self.optimizer.param_groups:
            group['lr'] = lr
        metrics = ppo_update(self.model, self.optimizer, rollout, self.config, self.generator,
                             self.anchor_model, self.anchor_actions)
        self.n_updates += 1
        self._new_sde_draws()  # gSDE: a new sigma (SB3 draws at each rollout)
        if self.eval_model is not None:
            self._average()
        with torch.no_grad():
            # Gaussian: sigma over raw actions; Beta: the env action's std over the rollout
            std = float(self.model.std(rollout.obs).mean())
        metrics.update(
            std=std,
            explained_variance=explained_variance(values, returns),
            rollout_len=float(len(values)),
            mean_reward=float(rewards.mean()),
            n_updates=float(self.n_updates),
            n_transitions=float(self.n_transitions),
        )
        for buf in self.buffers:
            buf.clear()
        return metrics

    def _stream_gae(self, stream: int, buf: RolloutBuffer, last_obs):
        """(advantages, returns) of one stream's stored transitions, float64."""
        n = len(buf)
        last_done = bool(buf.dones[n - 1])
        if last_obs is None and not last_done:
            raise CurlaAgentError(
                f'update() needs last_obs of stream {stream} (the state after its last '
                'transition) unless that transition ended its episode'
            )
        last_value = 0.0 if last_done else self.value(last_obs)
        return compute_gae(buf.rewards[:n], buf.values[:n].astype(np.float64), buf.dones[:n],
                           last_value, self.config.gamma, self.config.gae_lambda)

    # -- checkpoints ----------------------------------------------------------------------

    def state_dict(self, rollouts: bool = False) -> dict:
        """Everything needed to resume: weights, optimizer, RNG, counters, config.

        With `rollouts`, also every stream's unfinished rollout, so that a resume from this
        moment trains exactly as the run would have gone on. Only the caller knows whether
        the moment is one to resume from: an episode's end, with no transition awaiting
        its reward (`OnlineAgent.save`).
        """
        state = {
            'format': 'curla_agent.ppo/1',
            'config': config_to_dict(self.config),
            'model': self.model.state_dict(),
            'optimizer': self.optimizer.state_dict(),
            'generator': self.generator.get_state(),
            'n_updates': self.n_updates,
            'n_transitions': self.n_transitions,
        }
        if self.eval_model is not None:
            state['eval_model'] = self.eval_model.state_dict()
        if self.anchor_model is not None:
            state['anchor_model'] = self.anchor_model.state_dict()
            state['anchor_actions'] = self.anchor_actions
        if rollouts:
            state['rollouts'] = [buf.state_dict() for buf in self.buffers]
            if self.config.sde:
                state['sde_noise'] = {'matrices': list(self._sde_noise),
                                      'age': list(self._sde_age)}
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore from `state_dict()`, with its rollouts if it has them and they fit.

        Without them (a checkpoint of another moment, of another number of streams, or
        from before rollouts were kept) the rollouts start empty: the transitions since
        the last update are not learned from.
        """
        if state.get('format') != 'curla_agent.ppo/1':
            raise CheckpointError(
                f"not a curla_agent PPO checkpoint (format {state.get('format')!r}, "
                "expected 'curla_agent.ppo/1')"
            )
        saved = {**_MATCH_DEFAULTS, **state['config']}
        mine = config_to_dict(self.config)
        wrong = {k: (saved.get(k), mine[k]) for k in _MATCH_FIELDS
                 if tuple_if_list(saved.get(k)) != tuple_if_list(mine[k])}
        if (saved.get('sde_sample_freq', 0) > 0) != self.config.sde:  # log_std's shape
            wrong['sde_sample_freq'] = (saved.get('sde_sample_freq', 0), mine['sde_sample_freq'])
        saved_dims, dims = len(saved['action_low']), len(mine['action_low'])
        self.trained_actions = min(saved_dims, dims)
        linear = (saved.get('action_distribution') == mine['action_distribution'] == 'linear'
                  and not self.config.sde)
        saved_measurements = int(saved.get('n_measurements', mine['n_measurements']))
        if saved_measurements < mine['n_measurements']:
            # Measurements added after the saved ones (the range sensor for a stage-1
            # policy) get zero input weights: `widen_policy_inputs`.
            wrong.pop('n_measurements', None)
        if linear and saved_dims <= dims:
            # The linear mean is in action units and unbounded: the box only clips what the
            # env gets (and sets the bound loss), so it may change, e.g. a brake for traffic,
            # and components may be added after the saved ones (`widen_policy_state`).
            wrong.pop('action_low', None)
            wrong.pop('action_high', None)
        if wrong:
            raise CheckpointError(
                'checkpoint does not fit this model; (saved, configured) differ: '
                + ', '.join(f'{k}={v[0]} vs {v[1]}' for k, v in wrong.items())
            )

        widened = saved_dims < dims or saved_measurements < self.config.n_measurements

        def policy(part: dict) -> dict:
            if saved_measurements < self.config.n_measurements:
                part = widen_policy_inputs(part, saved_measurements, self.config)
            return widen_policy_state(part, self.config) if saved_dims < dims else part

        self.model.load_state_dict(policy(state['model']))
        if self.eval_model is not None:
            # A checkpoint from before eval_ema was set starts the average at its weights.
            self.eval_model.load_state_dict(policy(state.get('eval_model', state['model'])))
        if 'anchor_model' in state:
            self.anchor_model = self._frozen(self.model)
            self.anchor_model.load_state_dict(policy(state['anchor_model']))
            self.anchor_actions = int(state.get('anchor_actions', dims))
        else:
            self.anchor_model = None
        for model in (self.model, self.eval_model, self.anchor_model):
            if model is not None:  # the configured box, whatever the checkpoint's was
                model.action_center.copy_(self.model_box[0])
                model.action_half_range.copy_(self.model_box[1])
        optimizer = per_parameter_optimizer_state(state['optimizer'],
                                                  list(self.model.parameters()))
        if widened:  # fresh moments for the widened tensors
            shapes = [p.shape for p in self.model.parameters()]
            optimizer = {**optimizer, 'state': {
                i: v for i, v in optimizer['state'].items()
                if v['exp_avg'].shape == shapes[i]}}
        self.optimizer.load_state_dict(optimizer)
        self.generator.set_state(state['generator'])
        self.n_updates = int(state['n_updates'])
        self.n_transitions = int(state['n_transitions'])
        saved = state.get('rollouts')
        fits = isinstance(saved, list) and len(saved) == len(self.buffers)
        if not (fits and all([buf.load_state_dict(part)  # every stream, or none
                              for buf, part in zip(self.buffers, saved, strict=True)])):
            for buf in self.buffers:
                buf.clear()
        # gSDE: the matrices in use go on (a checkpoint with rollouts holds them); else new
        noise = state.get('sde_noise')
        if noise is not None and len(noise['matrices']) == self.streams:
            self._sde_noise, self._sde_age = list(noise['matrices']), list(noise['age'])
        else:
            self._new_sde_draws()

    def save(self, path: str | os.PathLike, extra: dict | None = None,
             rollouts: bool = False):
        """Write a checkpoint atomically; `extra` adds caller counters (episodes, ...).

        `rollouts`: keep the unfinished rollouts too (see `state_dict`).
        """
        state = self.state_dict(rollouts)
        state['extra'] = dict(extra or {})
        return save_checkpoint(path, state)

    def load(self, path: str | os.PathLike) -> dict:
        """Restore from a checkpoint file; return its `extra` dict."""
        state = load_checkpoint(path)
        self.load_state_dict(state)
        return dict(state.get('extra', {}))


def widen_policy_state(model_state: dict, config: PPOConfig) -> dict:
    """A linear Gaussian policy's weights with action components added after its own.

    Each added component k starts with a mean of config.action_low[k] whatever the state
    (a zero weight row, that bias) and sigma = initial_std: for a brake added to a trained
    (steer, throttle) policy, a mean at the box's lower edge that `Control.from_action`
    reads as no brake, with a few samples above it to explore. The saved components and
    the value function are untouched.
    """
    state = dict(model_state)
    weight, bias = state['mean_head.weight'], state['mean_head.bias']
    old, new = bias.shape[0], config.action_dim
    if old >= new:
        return state
    added = new - old
    state['mean_head.weight'] = torch.cat([weight, weight.new_zeros(added, weight.shape[1])])
    state['mean_head.bias'] = torch.cat(
        [bias, torch.tensor(config.action_low[old:], dtype=bias.dtype)])
    log_std = state['log_std']
    state['log_std'] = torch.cat(
        [log_std, log_std.new_full((added,), math.log(config.initial_std))])
    low = torch.tensor(config.action_low, dtype=torch.float32)
    high = torch.tensor(config.action_high, dtype=torch.float32)
    state['action_center'], state['action_half_range'] = (high + low) / 2, (high - low) / 2
    return state


def widen_policy_inputs(model_state: dict, saved_measurements: int,
                        config: PPOConfig) -> dict:
    """A policy's weights for observations with measurements added after its own.

    Each stacked frame is (latent, measurements); the added measurements of every frame get
    zero weights in the first layers of the policy and the value function, so both compute
    what they did whatever the new inputs read (the range sensor added to a stage-1 policy
    that never needed it). The rest is untouched.
    """
    state = dict(model_state)
    old_frame = config.z_dim + saved_measurements
    new_frame = config.z_dim + config.n_measurements
    kept = [f * new_frame + j for f in range(config.obs_stack) for j in range(old_frame)]
    for name in ('pi_body.0.weight', 'vf_body.0.weight'):
        weight = state[name]
        if weight.shape[1] != old_frame * config.obs_stack:
            raise CheckpointError(f'{name} has {weight.shape[1]} inputs; '
                                  f'{old_frame * config.obs_stack} expected')
        wide = weight.new_zeros(weight.shape[0], new_frame * config.obs_stack)
        wide[:, kept] = weight
        state[name] = wide
    return state


def tuple_if_list(value):
    """Normalize list/tuple config values so a round trip compares equal."""
    return tuple(value) if isinstance(value, list | tuple) else value


def learning_rate(config: PPOConfig, n_transitions: int) -> float:
    """The learning rate of an update after `n_transitions` (`PPOConfig.lr_anneal_steps`)."""
    if config.lr_anneal_steps <= 0:
        return config.lr
    return config.lr * max(0.0, 1.0 - n_transitions / config.lr_anneal_steps)


def per_parameter_optimizer_state(state: dict, params: list[torch.Tensor]) -> dict:
    """Adam's state with one entry per parameter, from either checkpoint layout.

    Checkpoints of the hand-written update (December 2026) hold one flat parameter: its
    moments are split back in `parameters()` order.
    """
    groups = state['param_groups']
    if len(groups) != 1 or len(groups[0]['params']) != 1 or len(params) == 1:
        return state
    flat = state['state'].get(groups[0]['params'][0])
    per_param = {}
    if flat is not None:
        sizes = [p.numel() for p in params]
        moments = {key: flat[key].split(sizes) for key in ('exp_avg', 'exp_avg_sq')}
        for i, p in enumerate(params):
            per_param[i] = {'step': flat['step'].clone(),
                            **{key: moments[key][i].reshape(p.shape).clone()
                               for key in moments}}
    return {'state': per_param,
            'param_groups': [{**groups[0], 'params': list(range(len(params)))}]}
