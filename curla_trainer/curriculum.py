"""The three agents' curricula (paper section 5) and the schedule the trainer node follows.

Agents (paper section 4, "CuRLA", "One-Fold CL", "SCA"):

- `sca`: original reward (eq 1), traffic from episode 1, never a collision penalty;
- `onefold`: revised reward (eq 2), traffic from episode 1, collision penalty from the switch;
- `curla`: revised reward, no traffic and no penalty until the switch, then both.

Schedule: `train_episodes` training episodes; after every `eval_every` training episodes one
evaluation round (deterministic policy, lap start): one pass of `eval_episodes` episodes per
evaluation action of `eval_actions`, in that order (e.g. the paper's greedy clip(mean),
then our E[clip(a)]). The round counts once all its passes are done. Evaluation
episodes never count as training episodes. Stage 1 runs before the switch, stage 2 from
it: with `SwitchMode.FIXED` (the paper) the switch is at training episode
`switch_episode` (0-based, i.e. after 1,500 episodes); with `SwitchMode.GATED` (beyond the
paper) it comes as soon as the mean evaluation laps of the last `gate_window` rounds reach
`gate_laps` (and at least `gate_min_episode` training episodes are done), with
`switch_episode` as the fallback. An evaluation episode runs in the current stage's
environment (its traffic) with the current stage's reward.

Step budgets (beyond the paper): with `total_steps` the run trains for that many
environment steps instead of `train_episodes` episodes; the training episode that reaches
the budget is cut there (a truncation), the fixed switch comes at `switch_step` (default
`switch_fraction` = 1500/3500 of the budget, the paper's point) and, with
`eval_every_steps`, evaluation rounds come every that many training steps. Evaluation
steps never count against the budget.

Seeds: training episode i uses `base_seed + i`; evaluation episode j (counted over the run,
one pass) uses `base_seed + EVAL_SEED_OFFSET + j`, so both are reproducible on resume and
never collide. Every pass of a round uses the same seeds: episode k of each pass drives the
same traffic, so the actions compare on the same episodes.

Start point (`StartPoints`): in training, the last `checkpoint_spacing_m` checkpoint the agent
reached (as the reference code does: 50 m, kept across episodes, wrapped at the lap
length); `StartPolicy.LAP_START` turns it off. Evaluation always starts at the lap start.

The whole state is a JSON-able dict (`Curriculum.to_dict` / `from_dict`) for `--resume`.
"""

import json
import math
from dataclasses import asdict, dataclass, field
from enum import Enum
from typing import Any

from curla_sim.configtools import coerce_fields, config_from_dict, config_to_dict, parse_enum
from curla_trainer.errors import ConfigError, CurlaTrainerError
from curla_trainer.rewards import DEFAULT_CONFIG, RewardConfig, RewardKind, StepReward

EVAL_SEED_OFFSET = 1_000_000
STATE_VERSION = 1
EVAL_ACTIONS = ('expected', 'mean')
"""Evaluation actions: E[clip(a)] (ours, the default) or clip(mean) (the paper's greedy)."""
PAPER_SWITCH_FRACTION = 1500 / 3500
"""The paper's switch point as a fraction of the training budget (1,500 of 3,500 episodes)."""


class CurriculumError(CurlaTrainerError):
    """The schedule was fed an episode it did not plan, or a state it cannot read."""


class SwitchMode(Enum):
    """How stage 2 starts."""

    FIXED = 'fixed'
    """At training episode `switch_episode` (the paper: 1,500)."""
    GATED = 'gated'
    """When the evaluation laps reach `gate_laps`, `switch_episode` as the fallback."""


class StartPolicy(Enum):
    """Where training episodes start."""

    CHECKPOINT = 'checkpoint'
    """The last checkpoint the agent reached in training (the reference code)."""
    LAP_START = 'lap_start'
    """Always the lap start."""


@dataclass(frozen=True)
class AgentSpec:
    """What distinguishes the three agents (paper section 4)."""

    name: str
    """Agent name as on the command line."""
    reward: RewardKind
    """Eq 1 (SCA) or eq 2 (revised)."""
    traffic_stage1: bool
    """Traffic before the switch."""
    traffic_stage2: bool
    """Traffic from the switch."""
    penalty_stage1: bool
    """Collision penalty (eq 9) before the switch."""
    penalty_stage2: bool
    """Collision penalty from the switch."""

    def traffic(self, stage: int) -> bool:
        """Whether the stage has traffic."""
        return self.traffic_stage1 if stage == 1 else self.traffic_stage2

    def penalty(self, stage: int) -> bool:
        """Whether the stage has the collision penalty."""
        return self.penalty_stage1 if stage == 1 else self.penalty_stage2


AGENTS: dict[str, AgentSpec] = {
    'sca': AgentSpec('sca', RewardKind.SCA, True, True, False, False),
    'onefold': AgentSpec('onefold', RewardKind.REVISED, True, True, False, True),
    'curla': AgentSpec('curla', RewardKind.REVISED, False, True, False, True),
}


def agent_spec(name: str) -> AgentSpec:
    """The spec of a named agent; the error lists the valid names."""
    try:
        return AGENTS[name]
    except KeyError:
        valid = ', '.join(AGENTS)
        raise ConfigError(f'unknown agent {name!r}; valid agents: {valid}') from None


@dataclass(frozen=True)
class CurriculumConfig:
    """The training protocol (paper section 5) and our additions."""

    train_episodes: int = 3500
    """Training episodes (paper: "All models are trained for 3500 episodes")."""
    switch_episode: int = 1500
    """Training episode where stage 2 starts (paper: "After 1500 episodes")."""
    eval_every: int = 10
    """Training episodes between evaluation rounds, 0 = none (paper: "once every 10")."""
    eval_episodes: int = 1
    """Evaluation episodes per round (paper: one, implied)."""
    traffic: int = 20
    """Traffic cars in a traffic stage (not in the paper; our sim's default scene)."""
    switch_mode: SwitchMode = SwitchMode.FIXED
    """Fixed switch (paper) or performance-gated switch (beyond the paper)."""
    gate_laps: float = 0.5
    """Gated switch: mean evaluation laps that trigger it (beyond the paper)."""
    gate_window: int = 3
    """Gated switch: evaluation rounds averaged for the gate (beyond the paper)."""
    gate_min_episode: int = 100
    """Gated switch: earliest training episode it may happen (beyond the paper)."""
    start_policy: StartPolicy = StartPolicy.CHECKPOINT
    """Training start point: last checkpoint reached (reference code) or the lap start."""
    checkpoint_spacing_m: float = 50.0
    """Distance between start checkpoints, m (reference code: 50 m)."""
    base_seed: int = 0
    """Seed of training episode 0; see the module docstring for the scheme."""
    total_steps: int = 0
    """Training budget in environment steps, 0 = in episodes (`train_episodes`). Episodes
    run from 100 to 9,000 steps in our sim, so only a step budget is a compute budget."""
    switch_step: int = 0
    """Step budget: training step where stage 2 starts; 0 = `switch_fraction` of the budget."""
    switch_fraction: float = PAPER_SWITCH_FRACTION
    """Step budget: the switch as a fraction of `total_steps` (paper: 1500/3500)."""
    eval_every_steps: int = 0
    """Evaluate every this many training steps instead of every `eval_every` episodes (0 =
    by episodes)."""
    eval_actions: tuple[str, ...] = ('expected',)
    """Evaluation actions, one pass of `eval_episodes` episodes each per round, in this
    order: 'expected' (E[clip(a)], ours) and/or 'mean' (clip(mean), the paper's greedy).
    The paper's study runs ('mean', 'expected'). A loop that runs more than one must
    switch the agent's action per episode (the in-process loop does)."""

    def __post_init__(self):
        coerce_fields(self)
        object.__setattr__(self, 'eval_actions', parse_eval_actions(self.eval_actions))
        for name in ('train_episodes', 'switch_episode', 'eval_every', 'traffic',
                     'gate_min_episode', 'base_seed', 'total_steps', 'switch_step',
                     'eval_every_steps'):
            value = getattr(self, name)
            if int(value) != value or value < 0:
                raise ConfigError(f'CurriculumConfig.{name} must be an integer >= 0, got {value}')
        for name in ('eval_episodes', 'gate_window'):
            value = getattr(self, name)
            if int(value) != value or value < 1:
                raise ConfigError(f'CurriculumConfig.{name} must be an integer >= 1, got {value}')
        if not (math.isfinite(self.gate_laps) and self.gate_laps >= 0.0):
            raise ConfigError(f'CurriculumConfig.gate_laps must be >= 0, got {self.gate_laps}')
        spacing = self.checkpoint_spacing_m
        if not (math.isfinite(spacing) and spacing > 0.0):
            raise ConfigError(f'CurriculumConfig.checkpoint_spacing_m must be > 0, got {spacing}')
        if not (math.isfinite(self.switch_fraction) and 0.0 <= self.switch_fraction <= 1.0):
            raise ConfigError('CurriculumConfig.switch_fraction must be in [0, 1], got '
                              f'{self.switch_fraction}')
        if self.total_steps and self.switch_step > self.total_steps:
            raise ConfigError(f'CurriculumConfig.switch_step ({self.switch_step}) is beyond '
                              f'total_steps ({self.total_steps})')

    @property
    def round_episodes(self) -> int:
        """Evaluation episodes in one round: `eval_episodes` per action."""
        return self.eval_episodes * len(self.eval_actions)

    @property
    def step_budget(self) -> bool:
        """True when the run's budget is `total_steps` environment steps."""
        return self.total_steps > 0

    @property
    def switch_at_step(self) -> int:
        """Step budget: the training step where stage 2 starts."""
        if self.switch_step:
            return self.switch_step
        return int(round(self.switch_fraction * self.total_steps))

    def to_dict(self) -> dict:
        """Plain JSON/YAML-friendly dict (enums as their string values)."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> 'CurriculumConfig':
        """Inverse of `to_dict`; unknown keys raise ConfigError listing the valid ones."""
        return config_from_dict(cls, data)


def parse_eval_actions(value) -> tuple[str, ...]:
    """('mean', 'expected') from a tuple, a list or 'mean,expected'; checked, in order."""
    if isinstance(value, str):
        value = [part.strip() for part in value.split(',') if part.strip()]
    try:
        actions = tuple(str(a) for a in value)
    except TypeError:
        raise ConfigError(f'eval_actions must be a list of actions, got {value!r}') from None
    valid = ', '.join(EVAL_ACTIONS)
    if not actions:
        raise ConfigError(f'eval_actions needs at least one action ({valid})')
    bad = [a for a in actions if a not in EVAL_ACTIONS]
    if bad:
        raise ConfigError(f'eval_actions: unknown {bad}; valid: {valid}')
    if len(set(actions)) != len(actions):
        raise ConfigError(f'eval_actions lists an action twice: {list(actions)}')
    return actions


@dataclass(frozen=True)
class EpisodePlan:
    """Everything the trainer needs to run the next episode."""

    episode: int
    """Global episode index (training and evaluation, 0-based)."""
    train_episode: int
    """Training episodes done before this one (= this one's training index if training)."""
    evaluation: bool
    """Evaluation episode: deterministic policy, lap start, does not count as training."""
    eval_index: int
    """Evaluation episodes done before this one (over the run)."""
    agent: str
    """Agent name."""
    stage: int
    """1 before the switch, 2 from it."""
    reward: RewardKind
    """Eq 1 or eq 2."""
    penalty: bool
    """Collision penalty (eq 9) on."""
    traffic: int
    """Traffic cars."""
    seed: int
    """Seed for the sim reset."""
    start_s: float
    """Start position along the lap, m."""
    start_policy: StartPolicy
    """How start_s was chosen (LAP_START for evaluation)."""
    eval_action: str = ''
    """The evaluation action of this episode ('expected' or 'mean'); '' in training, and
    in an evaluation schedule that names none (the agent's own setting)."""

    def step_reward(self, config: RewardConfig = DEFAULT_CONFIG) -> StepReward:
        """The reward function of this episode."""
        return StepReward(self.reward, self.penalty, config)

    def record_fields(self) -> dict[str, Any]:
        """The keyword arguments `EpisodeTracker.record` needs from the plan."""
        return dict(
            episode=self.episode, train_episode=self.train_episode, agent=self.agent,
            stage=self.stage, evaluation=self.evaluation, seed=self.seed, traffic=self.traffic,
            start_s=self.start_s, eval_action=self.eval_action,
        )


class StartPoints:
    """The training start-point rule: the last checkpoint reached, kept across episodes.

    Positions are metres of arc length from the lap start, unwrapped (the 50 m checkpoints
    go on counting past the lap line, as the reference code's waypoint index does); the
    start handed to the sim is wrapped into [0, track_length_m) when the length is known.
    """

    def __init__(
        self,
        policy: StartPolicy | str = StartPolicy.CHECKPOINT,
        spacing_m: float = 50.0,
        track_length_m: float | None = None,
        checkpoint_s: float = 0.0,
    ):
        self.policy = parse_enum(StartPolicy, policy)
        self.spacing_m = float(spacing_m)
        if track_length_m is not None and not track_length_m > 0.0:
            raise ConfigError(f'track_length_m must be > 0 or None, got {track_length_m}')
        self.track_length_m = track_length_m
        self.checkpoint_s = float(checkpoint_s)
        self._episode_start_s = 0.0
        self._training = False

    def _wrap(self, s: float) -> float:
        if self.track_length_m is None:
            return s
        return s % self.track_length_m

    def start_for(self, evaluation: bool) -> float:  # mirrors the plan field
        """Where the next episode starts (wrapped), without starting it."""
        if evaluation or self.policy is StartPolicy.LAP_START:
            return 0.0
        return self._wrap(self.checkpoint_s)

    def begin_episode(self, evaluation: bool) -> float:
        """Start an episode; returns its start_s."""
        self._training = not evaluation
        self._episode_start_s = 0.0 if evaluation else self.checkpoint_s
        if self.policy is StartPolicy.LAP_START:
            self._episode_start_s = 0.0
        return self.start_for(evaluation)

    def observe(self, laps: float) -> float:
        """Feed the episode's laps at a step; moves the checkpoint in training only.

        Needs the track length (laps -> metres); without it this is a no-op.
        Returns the (unwrapped) checkpoint.
        """
        if self._training and self.track_length_m is not None and math.isfinite(laps):
            reached = self._episode_start_s + laps * self.track_length_m
            checkpoint = math.floor(reached / self.spacing_m) * self.spacing_m
            self.checkpoint_s = max(self.checkpoint_s, checkpoint)
        return self.checkpoint_s


@dataclass
class CurriculumState:
    """The counters of a run: all a resumed run needs to carry on."""

    episodes_done: int = 0
    """Episodes finished (training and evaluation)."""
    train_done: int = 0
    """Training episodes finished."""
    evals_done: int = 0
    """Evaluation episodes finished."""
    eval_rounds_done: int = 0
    """Completed evaluation rounds."""
    round_laps: list[float] = field(default_factory=list)
    """Laps of the evaluation episodes of the round in progress (every pass, in order)."""
    eval_round_laps: list[float] = field(default_factory=list)
    """Mean laps of every completed evaluation round's last pass (the gate reads the last
    rounds; with ('mean', 'expected') that is the expected action's pass)."""
    switched_at: int | None = None
    """Training episode where stage 2 started, None while in stage 1."""
    checkpoint_s: float = 0.0
    """Unwrapped training start checkpoint, m."""
    train_steps: int = 0
    """Environment steps (transitions) of the finished training episodes."""


class Curriculum:
    """One agent's schedule: `next_episode()`, then `report(record)` when it ends."""

    saves_checkpoints = True
    """The trainer checkpoints the agent along this schedule (not when only evaluating)."""

    def __init__(
        self,
        agent: AgentSpec | str,
        config: CurriculumConfig | None = None,
        state: CurriculumState | None = None,
        track_length_m: float | None = None,
    ):
        self.agent = agent if isinstance(agent, AgentSpec) else agent_spec(agent)
        self.config = config or CurriculumConfig()
        self.state = state or CurriculumState()
        self.starts = StartPoints(
            self.config.start_policy, self.config.checkpoint_spacing_m, track_length_m,
            self.state.checkpoint_s,
        )
        self._apply_fixed_switch()

    @classmethod
    def from_name(
        cls, name: str, config: CurriculumConfig | None = None, **kwargs
    ) -> 'Curriculum':
        """`Curriculum.from_name('curla')`; unknown names list the valid ones."""
        return cls(agent_spec(name), config, **kwargs)

    # -- schedule ---------------------------------------------------------------------

    @property
    def stage(self) -> int:
        """Current stage: 1 before the switch, 2 from it."""
        return 1 if self.state.switched_at is None else 2

    @property
    def eval_due(self) -> bool:
        """An evaluation round is owed for the training episodes (or steps) done."""
        if self.config.eval_every_steps:
            owed = self.state.train_steps // self.config.eval_every_steps
        elif self.config.eval_every:
            owed = self.state.train_done // self.config.eval_every
        else:
            return False
        return owed > self.state.eval_rounds_done

    @property
    def training_done(self) -> bool:
        """The training budget (episodes, or steps with `total_steps`) is used up."""
        if self.config.step_budget:
            return self.state.train_steps >= self.config.total_steps
        return self.state.train_done >= self.config.train_episodes

    @property
    def finished(self) -> bool:
        """All training episodes (or steps) and the evaluations they earned are done."""
        return self.training_done and not self.eval_due

    @property
    def steps_left(self) -> int | None:
        """Step budget: training steps the next training episode may take; None without one."""
        if not self.config.step_budget:
            return None
        return max(self.config.total_steps - self.state.train_steps, 0)

    def progress(self, record) -> str:
        """How far the run is after `record`, for the progress line."""
        if self.config.step_budget:
            return f'steps {record.total_steps}/{self.config.total_steps}'
        return f'train {record.train_episode}/{self.config.train_episodes}'

    def _apply_fixed_switch(self) -> None:
        if self.state.switched_at is not None:
            return
        if self.config.step_budget:
            due = self.state.train_steps >= self.config.switch_at_step
        else:
            due = self.state.train_done >= self.config.switch_episode
        if due:
            self.state.switched_at = self.state.train_done

    def next_episode(self) -> EpisodePlan | None:
        """The next episode to run (None when finished); asking twice gives the same plan."""
        if self.finished:
            return None
        state, agent, cfg = self.state, self.agent, self.config
        is_eval = self.eval_due
        stage = self.stage
        eval_action = ''
        if is_eval:
            # Position in the round: pass (which action) and episode k of the pass. Every
            # pass of a round uses the round's seeds; with one action j = evals_done.
            done = len(state.round_laps)
            actions = cfg.eval_actions
            eval_action = actions[(done // cfg.eval_episodes) % len(actions)]
            j = (state.evals_done - done) // len(actions) + done % cfg.eval_episodes
            seed = cfg.base_seed + EVAL_SEED_OFFSET + j
        else:
            seed = cfg.base_seed + state.train_done
        return EpisodePlan(
            episode=state.episodes_done,
            train_episode=state.train_done,
            evaluation=is_eval,
            eval_index=state.evals_done,
            agent=agent.name,
            stage=stage,
            reward=agent.reward,
            penalty=agent.penalty(stage),
            traffic=self.config.traffic if agent.traffic(stage) else 0,
            seed=seed,
            start_s=self.starts.start_for(is_eval),
            start_policy=StartPolicy.LAP_START if is_eval else self.config.start_policy,
            eval_action=eval_action,
        )

    def begin(self, plan: EpisodePlan) -> None:
        """Tell the start-point rule an episode starts (call before feeding its steps)."""
        self.starts.begin_episode(plan.evaluation)

    def observe_laps(self, laps: float) -> None:
        """Feed a step's laps (moves the training checkpoint; no-op in evaluation)."""
        self.state.checkpoint_s = self.starts.observe(laps)

    def report(self, episode: int, evaluation: bool, laps: float,
               steps: int = 0) -> None:
        """Count a finished episode (pass the record's episode, evaluation, laps and steps)."""
        plan = self.next_episode()
        if plan is None or plan.episode != episode or plan.evaluation != bool(evaluation):
            raise CurriculumError(
                f'report of episode {episode} (evaluation={evaluation}) does not match the plan '
                f'{None if plan is None else (plan.episode, plan.evaluation)}'
            )
        state = self.state
        state.episodes_done += 1
        if evaluation:
            state.evals_done += 1
            state.round_laps.append(float(laps))
            if len(state.round_laps) >= self.config.round_episodes:
                last_pass = state.round_laps[-self.config.eval_episodes:]
                state.eval_round_laps.append(sum(last_pass) / len(last_pass))
                state.round_laps = []
                state.eval_rounds_done += 1
                self._maybe_gate_switch()
        else:
            state.train_done += 1
            state.train_steps += int(steps)
        self._apply_fixed_switch()

    def _maybe_gate_switch(self) -> None:
        cfg, state = self.config, self.state
        if cfg.switch_mode is not SwitchMode.GATED or state.switched_at is not None:
            return
        window = state.eval_round_laps[-cfg.gate_window:]
        if (
            len(window) == cfg.gate_window
            and state.train_done >= cfg.gate_min_episode
            and sum(window) / len(window) >= cfg.gate_laps
        ):
            state.switched_at = state.train_done

    # -- serialization ----------------------------------------------------------------

    def to_dict(self) -> dict:
        """JSON-able snapshot: agent name, config and counters."""
        return {
            'version': STATE_VERSION,
            'agent': self.agent.name,
            'config': self.config.to_dict(),
            'state': asdict(self.state),
        }

    def to_json(self) -> str:
        """`to_dict` as JSON text."""
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict, track_length_m: float | None = None) -> 'Curriculum':
        """Rebuild a curriculum from `to_dict` output."""
        if data.get('version') != STATE_VERSION:
            raise CurriculumError(
                f'curriculum state version {data.get("version")!r}; this code reads '
                f'version {STATE_VERSION}'
            )
        try:
            state = CurriculumState(**data['state'])
            config = CurriculumConfig.from_dict(data['config'])
            agent = data['agent']
        except (KeyError, TypeError) as exc:
            raise CurriculumError(f'unreadable curriculum state: {exc}') from None
        return cls(agent_spec(agent), config, state, track_length_m)

    @classmethod
    def from_json(cls, text: str, track_length_m: float | None = None) -> 'Curriculum':
        """Inverse of `to_json`."""
        return cls.from_dict(json.loads(text), track_length_m)


class EvalSchedule(Curriculum):
    """`episodes` evaluation episodes from the lap start, nothing else (`curla eval`, `drive`).

    Evaluation episode j uses seed `base_seed + j` (the traffic's placement; an empty road
    is the same every time) and the agent's final-stage reward (stage 2: the collision
    penalty for curla and onefold), so returns compare with a run's late evaluations.
    `action` names the evaluation action on the plans and records ('' = none named); the
    agent must act with it (`evaluate.eval_params` sets both).
    """

    saves_checkpoints = False

    def __init__(self, agent: AgentSpec | str, episodes: int, traffic: int = 0,
                 base_seed: int = 0, track_length_m: float | None = None, action: str = ''):
        if int(episodes) != episodes or episodes < 1:
            raise ConfigError(f'evaluation needs >= 1 episode, got {episodes}')
        if action:
            parse_eval_actions([action])
        self.action = action
        config = CurriculumConfig(train_episodes=0, switch_episode=0, eval_every=0,
                                  traffic=traffic, base_seed=base_seed,
                                  start_policy=StartPolicy.LAP_START)
        super().__init__(agent, config, track_length_m=track_length_m)
        self.episodes = int(episodes)

    @property
    def finished(self) -> bool:
        """All evaluation episodes are done."""
        return self.state.evals_done >= self.episodes

    @property
    def steps_left(self) -> None:
        """No step budget: evaluation episodes run to their end."""
        return None

    def progress(self, record) -> str:
        """'eval 2/5' for the progress line."""
        return f'eval {record.episode + 1}/{self.episodes}'

    def next_episode(self) -> EpisodePlan | None:
        """The next evaluation episode (None when all are done)."""
        if self.finished:
            return None
        j = self.state.evals_done
        return EpisodePlan(
            episode=j, train_episode=0, evaluation=True, eval_index=j, agent=self.agent.name,
            stage=2, reward=self.agent.reward, penalty=self.agent.penalty(2),
            traffic=self.config.traffic, seed=self.config.base_seed + j, start_s=0.0,
            start_policy=StartPolicy.LAP_START, eval_action=self.action,
        )

    def report(self, episode: int, evaluation: bool, laps: float,
               steps: int = 0) -> None:
        """Count a finished evaluation episode."""
        plan = self.next_episode()
        if plan is None or plan.episode != episode or not evaluation:
            raise CurriculumError(f'report of episode {episode} (evaluation={evaluation}) does '
                                  'not match the evaluation schedule')
        self.state.episodes_done += 1
        self.state.evals_done += 1
