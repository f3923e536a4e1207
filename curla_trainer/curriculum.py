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

Workers (several lockstep loops feeding one learner, each running its own episode): the
schedule serves episodes in flight at once. `next_episode(worker)` is what that worker
would start now, `begin(plan)` starts it, `report(..., worker=)` counts it when it ends, in
any order between workers. The rules, each the one-worker rule read for N:

- Episodes are numbered in order of start (`begin`); a training episode's index, and so its
  seed `base_seed + index`, is fixed at its start. Plans and records carry the worker.
- Evaluation rounds run on worker 0 only, one episode after another as soon as it is free;
  the other workers keep getting training plans meanwhile (the agent acts for worker 0
  with a snapshot of the policy taken at the round's start, so a round's episodes carry
  the training counts of its start: `round_start`). The counters that make a round due
  (`eval_every` training episodes, `eval_every_steps` training steps) count finished
  training episodes and steps of all workers.
- The step budget counts the steps of all training workers: a training episode is cut when
  the finished training steps plus the steps of every training episode in flight reach
  `total_steps` (`steps_left_for`; a state not ending its episode promises one more step),
  so the run trains exactly `total_steps`. Once no step is left to promise, or every
  training episode of an episode budget has started, no worker gets a training plan
  (None; worker 0 still gets an owed round's episodes) while those in flight finish. The
  run is finished when the budget is used, no round is owed and nothing is in flight.
- The start checkpoint is shared: any training episode's progress moves it; each episode in
  flight keeps the start it began at.
- A switch (fixed at a step or episode count, or gated by evaluation rounds) happens when
  the finished counters reach it and applies to plans started after it. A fixed switch at
  (or past) the end of the budget never happens: no training is left for stage 2, so the
  rounds owed at the end evaluate the stage-1 policy in stage 1. A run resumed to a larger
  budget switches at its resume.
- Resume: the saved state counts finished episodes only. Episodes in flight at the save are
  lost (nothing of them was counted) and the workers start fresh ones. Lost numbers (and
  training indices) above every finished one are given again; one below a finished
  episode's stays a gap (`lost_episodes`: a metrics row it may have written after the save
  is dropped on resume). With one worker nothing is in flight at a checkpoint, and all of
  this is the sequential schedule, plan for plan.
"""

import copy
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
    traffic_share: float = 1.0
    """Share of a traffic stage's training episodes that have traffic, spread evenly by
    training episode number; the others drive the empty road with the stage's reward
    (1 = all, the paper; evaluations always have the stage's traffic)."""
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
        if not (math.isfinite(self.traffic_share) and 0.0 <= self.traffic_share <= 1.0):
            raise ConfigError('CurriculumConfig.traffic_share must be in [0, 1], got '
                              f'{self.traffic_share}')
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
    worker: int = 0
    """The rollout worker that runs it (0 with one; evaluations always run on 0)."""

    def step_reward(self, config: RewardConfig = DEFAULT_CONFIG) -> StepReward:
        """The reward function of this episode."""
        return StepReward(self.reward, self.penalty, config)

    def record_fields(self) -> dict[str, Any]:
        """The keyword arguments `EpisodeTracker.record` needs from the plan."""
        return dict(
            episode=self.episode, train_episode=self.train_episode, agent=self.agent,
            stage=self.stage, evaluation=self.evaluation, seed=self.seed, traffic=self.traffic,
            start_s=self.start_s, eval_action=self.eval_action, worker=self.worker,
        )


class StartPoints:
    """The training start-point rule: the last checkpoint reached, kept across episodes.

    Positions are metres of arc length from the lap start, unwrapped (the 50 m checkpoints
    go on counting past the lap line, as the reference code's waypoint index does); the
    start handed to the sim is wrapped into [0, track_length_m) when the length is known.
    `advance` moves the checkpoint for any episode given its start, so several episodes in
    flight share one checkpoint; `begin_episode` / `observe` do it for one episode at a time.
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
        return self._wrap(self.unwrapped_start(evaluation))

    def unwrapped_start(self, evaluation: bool) -> float:
        """Where an episode starting now starts, unwrapped (what `advance` takes)."""
        if evaluation or self.policy is StartPolicy.LAP_START:
            return 0.0
        return self.checkpoint_s

    def begin_episode(self, evaluation: bool) -> float:
        """Start an episode; returns its start_s."""
        self._training = not evaluation
        self._episode_start_s = self.unwrapped_start(evaluation)
        return self.start_for(evaluation)

    def observe(self, laps: float) -> float:
        """Feed the episode's laps at a step; moves the checkpoint in training only.

        Needs the track length (laps -> metres); without it this is a no-op.
        Returns the (unwrapped) checkpoint.
        """
        if self._training:
            self.advance(self._episode_start_s, laps)
        return self.checkpoint_s

    def advance(self, start_s: float, laps: float) -> float:
        """A training episode that started at unwrapped `start_s` has driven `laps`.

        Moves the checkpoint to the last one that episode reached, if further; needs the
        track length (a no-op without it). Returns the (unwrapped) checkpoint.
        """
        if self.track_length_m is not None and math.isfinite(laps):
            reached = start_s + laps * self.track_length_m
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
    episodes_started: int = 0
    """Episodes started (the next episode's number); below episodes_done only in a state
    from before the field, which means no episode was lost."""
    train_started: int = 0
    """Training episodes started (the next training index, so the next seed)."""
    lost_episodes: list[int] = field(default_factory=list)
    """Episodes in flight at the save whose numbers stay used (a finished episode has a
    higher one): a resumed run drops their metrics rows. Only several workers lose any."""

    def __post_init__(self):
        self.episodes_started = max(int(self.episodes_started), self.episodes_done)
        self.train_started = max(int(self.train_started), self.train_done)


SEQUENTIAL_FIELDS = ('episodes_started', 'train_started', 'lost_episodes')
"""CurriculumState fields a state file holds only when an episode was lost (several
workers): without them the started counters are the finished ones, so a one-worker run
writes the same trainer_state.json as before the fields existed."""


@dataclass
class Flight:
    """An episode in flight: started (`Curriculum.begin`), not reported yet."""

    plan: EpisodePlan
    """The plan it runs."""
    start_s: float
    """Its start, unwrapped (the checkpoint rule measures its progress from here)."""
    states: int = 0
    """Training states fed (`observe_laps`): one per step done or, for the last state,
    promised (a state that does not end the episode is followed by one more step)."""


class Curriculum:
    """One agent's schedule: `next_episode(worker)`, `begin(plan)`, `report(...)` at its end.

    With several workers the episodes of different workers are in flight at once; see the
    module docstring for the rules. With one worker (worker 0) this is the sequential
    schedule: each plan is begun and reported before the next is asked for.
    """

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
        self._flights: dict[int, Flight] = {}
        self._round_start: tuple[int, int] | None = None
        """(train_done, train_steps) when the round in progress began (None: no round)."""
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
    def in_flight(self) -> dict[int, EpisodePlan]:
        """The plans begun and not reported yet, by worker."""
        return {worker: flight.plan for worker, flight in self._flights.items()}

    @property
    def finished(self) -> bool:
        """All training episodes (or steps) and the evaluations they earned are done."""
        return self.training_done and not self.eval_due and not self._flights

    @property
    def round_start(self) -> tuple[int, int]:
        """(training episodes, training steps) done when the round in progress began.

        The current counts when no round is in progress. A round evaluates the policy of
        its start (the agent's snapshot) while other workers train on, so its episodes all
        carry these counts. A round resumed half done starts over from the resume's counts
        with the rest of its episodes.
        """
        return self._round_start or (self.state.train_done, self.state.train_steps)

    def _promised_steps(self, but: int | None = None) -> int:
        """Training steps of the episodes in flight (done or promised), `but` one worker's."""
        return sum(f.states for w, f in self._flights.items()
                   if w != but and not f.plan.evaluation)

    @property
    def steps_left(self) -> int | None:
        """Step budget: training steps a training episode started now may take; None without."""
        if not self.config.step_budget:
            return None
        return max(self.config.total_steps - self.state.train_steps - self._promised_steps(), 0)

    def steps_left_for(self, worker: int) -> int | None:
        """Step budget: transitions `worker`'s training episode may have in all; None without.

        The budget less the finished training steps and the other episodes in flight's: the
        episode is cut at the state whose index reaches it (`EpisodeTracker` step limit).
        Other workers' steps shrink it as they come, so the trainer asks at every state.
        """
        if not self.config.step_budget:
            return None
        left = (self.config.total_steps - self.state.train_steps
                - self._promised_steps(but=worker))
        return max(left, 0)

    @property
    def _training_left(self) -> bool:
        """A training episode may start now: budget steps (or episodes) not yet promised."""
        if self.config.step_budget:
            return self.steps_left > 0
        return self.state.train_started < self.config.train_episodes

    def progress(self, record) -> str:
        """How far the run is after `record`, for the progress line."""
        if self.config.step_budget:
            return f'steps {record.total_steps}/{self.config.total_steps}'
        return f'train {record.train_episode}/{self.config.train_episodes}'

    def _apply_fixed_switch(self) -> None:
        if self.state.switched_at is not None:
            return
        cfg = self.config
        if cfg.step_budget:
            at, done, budget = cfg.switch_at_step, self.state.train_steps, cfg.total_steps
        else:
            at, done, budget = cfg.switch_episode, self.state.train_done, cfg.train_episodes
        if at < budget and done >= at:
            self.state.switched_at = self.state.train_done

    def next_episode(self, worker: int = 0) -> EpisodePlan | None:
        """The episode `worker` would start now (None: nothing for it); changes nothing.

        Asking twice gives the same plan, and a worker with an episode in flight gets that
        one. Worker 0 runs the evaluation rounds; any worker gets training while training
        is left. Begin a plan before asking for another worker's: the next one's number
        and seed depend on it.
        """
        if worker in self._flights:
            return self._flights[worker].plan
        if self.finished:
            return None
        state, agent, cfg = self.state, self.agent, self.config
        is_eval = worker == 0 and self.eval_due
        if not is_eval and not self._training_left:
            return None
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
            seed = cfg.base_seed + state.train_started
        return EpisodePlan(
            episode=state.episodes_started,
            train_episode=self.round_start[0] if is_eval else state.train_started,
            evaluation=is_eval,
            eval_index=state.evals_done,
            agent=agent.name,
            stage=stage,
            reward=agent.reward,
            penalty=agent.penalty(stage),
            traffic=self._traffic(stage, is_eval, state.train_started),
            seed=seed,
            start_s=self.starts.start_for(is_eval),
            start_policy=StartPolicy.LAP_START if is_eval else self.config.start_policy,
            eval_action=eval_action,
            worker=int(worker),
        )

    def _traffic(self, stage: int, evaluation: bool, train_index: int) -> int:
        """Cars of an episode: the stage's, but for `traffic_share`.

        With a share below 1, training episode k has them iff floor((k + 1) * share) >
        floor(k * share) (share 0.5: every odd one).
        """
        if not self.agent.traffic(stage):
            return 0
        share = self.config.traffic_share
        if evaluation or share >= 1.0:
            return self.config.traffic
        has = math.floor((train_index + 1) * share) > math.floor(train_index * share)
        return self.config.traffic if has else 0

    def begin(self, plan: EpisodePlan) -> None:
        """Start `plan` on its worker (call before feeding its steps); fixes its number.

        `plan` must be what `next_episode(plan.worker)` gives now; beginning the worker's
        episode in flight again restarts it (same plan and start, its steps forgotten).
        """
        flight = self._flights.get(plan.worker)
        if flight is not None:
            if flight.plan != plan:
                raise CurriculumError(
                    f'worker {plan.worker} runs episode {flight.plan.episode}; report it '
                    f'before beginning episode {plan.episode}')
            flight.states = 0
            return
        expected = self.next_episode(plan.worker)
        if plan != expected:
            raise CurriculumError(
                f'episode {plan.episode} (worker {plan.worker}) is not the plan for that '
                f'worker now ({None if expected is None else expected.episode}); ask '
                'next_episode() again and begin that')
        self._flights[plan.worker] = Flight(plan, self.starts.unwrapped_start(plan.evaluation))
        self.state.episodes_started += 1
        if not plan.evaluation:
            self.state.train_started += 1
        elif self._round_start is None:
            self._round_start = (self.state.train_done, self.state.train_steps)

    def observe_laps(self, laps: float, worker: int = 0) -> None:
        """Feed a training state's laps: moves the shared checkpoint, counts the step.

        A no-op in evaluation and for a worker with nothing begun.
        """
        flight = self._flights.get(worker)
        if flight is None or flight.plan.evaluation:
            return
        flight.states += 1
        self.state.checkpoint_s = self.starts.advance(flight.start_s, laps)

    def report(self, episode: int, evaluation: bool, laps: float,
               steps: int = 0, worker: int = 0) -> None:
        """Count a finished episode (pass the record's episode, evaluation, laps and steps).

        It must be `worker`'s episode in flight, or, with nothing begun there, the plan
        `next_episode(worker)` gives (a caller that does not `begin`).
        """
        plan = self.next_episode(worker)
        if plan is None or plan.episode != episode or plan.evaluation != bool(evaluation):
            raise CurriculumError(
                f'report of episode {episode} (evaluation={evaluation}) does not match the plan '
                f'{None if plan is None else (plan.episode, plan.evaluation)} of worker '
                f'{worker}')
        if worker not in self._flights:
            self.begin(plan)
        del self._flights[worker]
        self._count(plan, laps, steps)

    def _count(self, plan: EpisodePlan, laps: float, steps: int) -> None:
        state = self.state
        state.episodes_done += 1
        if plan.evaluation:
            state.evals_done += 1
            state.round_laps.append(float(laps))
            if len(state.round_laps) >= self.config.round_episodes:
                last_pass = state.round_laps[-self.config.eval_episodes:]
                state.eval_round_laps.append(sum(last_pass) / len(last_pass))
                state.round_laps = []
                state.eval_rounds_done += 1
                self._round_start = None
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

    def saved_state(self) -> CurriculumState:
        """The state a resumed run starts from: the finished episodes', nothing in flight.

        The episodes in flight are lost. Their numbers (and training indices) at the top of
        the started ones are given again; a lost number below a finished episode's stays
        used, listed in `lost_episodes`.
        """
        state = copy.deepcopy(self.state)
        flying = {f.plan.episode for f in self._flights.values()}
        while state.episodes_started - 1 in flying:
            state.episodes_started -= 1
        state.lost_episodes = sorted(e for e in flying if e < state.episodes_started)
        training = {f.plan.train_episode for f in self._flights.values()
                    if not f.plan.evaluation}
        while state.train_started - 1 in training:
            state.train_started -= 1
        return state

    def to_dict(self) -> dict:
        """JSON-able snapshot for a resume: agent name, config and `saved_state()`.

        The started counters and lost episodes are written only when an episode was lost
        (SEQUENTIAL_FIELDS).
        """
        state = self.saved_state()
        data = asdict(state)
        if (state.episodes_started == state.episodes_done
                and state.train_started == state.train_done and not state.lost_episodes):
            for name in SEQUENTIAL_FIELDS:
                del data[name]
        return {
            'version': STATE_VERSION,
            'agent': self.agent.name,
            'config': self.config.to_dict(),
            'state': data,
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

    def next_episode(self, worker: int = 0) -> EpisodePlan | None:
        """The next evaluation episode (None when all are done); worker 0 runs them all."""
        if worker in self._flights:
            return self._flights[worker].plan
        if self.finished or worker != 0:
            return None
        j = self.state.evals_done
        return EpisodePlan(
            episode=j, train_episode=0, evaluation=True, eval_index=j, agent=self.agent.name,
            stage=2, reward=self.agent.reward, penalty=self.agent.penalty(2),
            traffic=self.config.traffic, seed=self.config.base_seed + j, start_s=0.0,
            start_policy=StartPolicy.LAP_START, eval_action=self.action,
        )

    def _count(self, plan: EpisodePlan, laps: float, steps: int) -> None:
        self.state.episodes_done += 1
        self.state.evals_done += 1
