"""The paper's reward functions (eqs 1-9), pure and importable.

Every function takes plain floats (alpha in rad, d in m, speed in km/h, collision intensity
in N s) and a `RewardConfig`; none of them ever returns NaN for finite (or infinite) input.
NaN input raises `RewardInputError`: a NaN status is a bug upstream and should not be
silently learned from.

Eq 8 above v_target (`high_form`): the paper's line (printed and figure alike) falls from
1 at v_target to 0 at v_max (default); the authors' released code falls from 1 to 0.5 at
v_max and goes on as 0.5 - 0.2 per km/h above it (`HighForm.CODE`). Eq 7 has one form.

Behaviour outside the paper's ranges (the paper only defines 0 <= v <= v_max, d <= d_max):

- negative speed (reversing) counts as 0 km/h: no speed reward for driving backwards;
- v > v_max (`above_max`): each speed reward's falling line is floored at 0 by default
  (`AboveMax.CLAMP`, ours: the paper's range r' in [-1, 1]); with `AboveMax.EXTEND` it goes
  on below zero without bound. For eq 7 that is the reference code's continuation
  (Vergara's `reward_functions.py`: "interpolate from [1, 0, -inf] over [target_speed,
  max_speed, inf]"); for eq 8 with `HighForm.CODE` it is the authors' code's; for eq 8
  with `HighForm.PAPER` it is ours, the paper's line (v_max - v)/(v_max - v_target)
  extended, which neither the paper nor the authors' code has;
- |d| > d_max: r_d = 0 (the reference clamps it the same way; the episode ends there anyway);
  d is signed in the sim, so |d| is used;
- |alpha| >= alpha_max: r_alpha = 0 (eq 3 itself);
- intensity < 1 (including negative): r_c = 0 (eq 9 itself).
"""

import math
from dataclasses import dataclass
from enum import Enum

from curla_sim.configtools import coerce_fields, config_from_dict, config_to_dict, parse_enum
from curla_sim.types import V_MAX_KMH
from curla_trainer.episode import Termination
from curla_trainer.errors import ConfigError, CurlaTrainerError


class RewardInputError(CurlaTrainerError, ValueError):
    """A reward input is NaN; the message names the input."""


class SpeedForm(Enum):
    """Which reading of eq 8 (the revised speed reward) between v_min and v_target."""

    FIGURE = 'figure'
    """The paper's figure: the continuous line (0,0)-(v_min,0.5)-(v_target,1)-(v_max,0)."""
    PRINTED = 'printed'
    """Eq 8 as printed: 0.5*v/v_min below v_min, then 1-(v_target-v)/(v_target-v_min)."""


class HighForm(Enum):
    """Which eq 8 (the revised speed reward) above v_target."""

    PAPER = 'paper'
    """The paper (printed and figure): (v_max - v)/(v_max - v_target), 1 -> 0 at v_max."""
    CODE = 'code'
    """The authors' code: 1 -> 0.5 at v_max, then 0.5 - 0.2 per km/h above v_max."""


class AboveMax(Enum):
    """What the speed rewards do above v_max, where the paper defines nothing."""

    CLAMP = 'clamp'
    """Floored at 0 (ours; the paper's line ends at (v_max, 0), so 0 above it)."""
    EXTEND = 'extend'
    """The falling line goes on below 0 without bound (eq 7: the reference code's; eq 8:
    the authors' code's with `HighForm.CODE`, ours with `HighForm.PAPER`)."""

    @classmethod
    def _missing_(cls, value):
        # 'reference' was EXTEND's old name (true for eq 7 only); old configs still load.
        return cls.EXTEND if value == 'reference' else None


class TerminalPenalty(Enum):
    """Which terminal steps get `terminal_reward` instead of the shaped reward."""

    NONE = 'none'
    """Never: the paper's equations only."""
    FAILURE = 'failure'
    """Off-lane and stopped endings only (not 3 laps done, not step cap / abort)."""
    ALL = 'all'
    """Every terminal state, 3 laps done included (the reference code's -10)."""


class CollisionMode(Enum):
    """Which intensity eq 9 sees at a step."""

    PER_STEP = 'per_step'
    """This step's intensity (0 when not touching)."""
    STICKY = 'sticky'
    """The last nonzero intensity sticks until the episode ends (the reference code)."""


class RewardKind(Enum):
    """Which combined reward an agent trains on."""

    SCA = 'sca'
    """Eq 1: r = r_alpha * r_d * r_v (the original reward, SCA)."""
    REVISED = 'revised'
    """Eq 2: r' = r_alpha * r_d * r_v' + r_c (CuRLA and One-Fold CL)."""



@dataclass(frozen=True)
class RewardConfig:
    """Constants and options of the reward functions (paper section 4.2, eqs 3-9)."""

    alpha_max_deg: float = 20.0
    """Heading error where r_alpha reaches 0, degrees (eq 3: alpha_max = 20 deg)."""
    d_max_m: float = 3.0
    """Lane-centre distance where r_d reaches 0, m (eq 4: d_max = 3)."""
    v_min_kmh: float = 15.0
    """Minimum speed v_min, km/h (eqs 7-8)."""
    v_target_kmh: float = 60.0
    """Target speed v_target, km/h (eqs 7-8)."""
    v_max_kmh: float = V_MAX_KMH
    """Maximum speed v_max, km/h (eqs 7-8)."""
    speed_form: SpeedForm = SpeedForm.FIGURE
    """Eq 8 from v_min to v_target: the paper's figure (continuous, default) or as printed."""
    high_form: HighForm = HighForm.PAPER
    """Eq 8 above v_target: the paper's 1 -> 0 at v_max (default) or the authors' code's."""
    above_max: AboveMax = AboveMax.CLAMP
    """Speed rewards above v_max: floored at 0 (default) or extended below 0, unbounded."""
    terminal: TerminalPenalty = TerminalPenalty.FAILURE
    """Terminal steps that get `terminal_reward` (not in the paper; reference: -10 on all)."""
    terminal_reward: float = -10.0
    """Reward of a penalised terminal step, replacing the shaped one (reference code: -10)."""
    collision_mode: CollisionMode = CollisionMode.PER_STEP
    """Intensity seen by eq 9: this step's (default) or the last one, sticky (reference)."""

    def __post_init__(self):
        coerce_fields(self)
        if not 0.0 < self.v_min_kmh < self.v_target_kmh < self.v_max_kmh:
            raise ConfigError(
                'RewardConfig: need 0 < v_min_kmh < v_target_kmh < v_max_kmh, got '
                f'{self.v_min_kmh}, {self.v_target_kmh}, {self.v_max_kmh}'
            )
        for name in ('alpha_max_deg', 'd_max_m'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ConfigError(f'RewardConfig.{name} must be a finite number > 0, got {value}')
        if not math.isfinite(self.terminal_reward):
            raise ConfigError(
                f'RewardConfig.terminal_reward must be finite, got {self.terminal_reward}'
            )

    @property
    def alpha_max_rad(self) -> float:
        """alpha_max in radians (pi/9 for the paper's 20 degrees)."""
        return math.radians(self.alpha_max_deg)

    def to_dict(self) -> dict:
        """Plain JSON/YAML-friendly dict (enums as their string values)."""
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict) -> 'RewardConfig':
        """Inverse of `to_dict`; unknown keys raise ConfigError listing the valid ones."""
        return config_from_dict(cls, data)


DEFAULT_CONFIG = RewardConfig()


def _checked(value: float, name: str) -> float:
    value = float(value)
    if math.isnan(value):
        raise RewardInputError(f'reward input {name} is NaN; expected a number')
    return value


CODE_REWARD_AT_MAX = 0.5
"""Eq 8 at v_max in the authors' code (`HighForm.CODE`); the paper has 0."""
CODE_SLOPE_ABOVE_MAX = 0.2
"""Drop of eq 8 per km/h above v_max in the authors' code (`HighForm.CODE`)."""


def _above_max(value: float, config: RewardConfig) -> float:
    """A falling line's value, floored at 0 unless `above_max` extends it (bites above v_max)."""
    if config.above_max is AboveMax.CLAMP:
        return max(value, 0.0)
    return value


def _falling_line(v: float, config: RewardConfig) -> float:
    """Eqs 7 and 8 (paper): 1 at v_target down to 0 at v_max, then per `above_max`."""
    value = (config.v_max_kmh - v) / (config.v_max_kmh - config.v_target_kmh)
    return _above_max(value, config)


def _code_falling_line(v: float, config: RewardConfig) -> float:
    """Eq 8 (authors' code): 1 at v_target to 0.5 at v_max, then -0.2 per km/h."""
    if v <= config.v_max_kmh:
        fraction = (v - config.v_target_kmh) / (config.v_max_kmh - config.v_target_kmh)
        return 1.0 - (1.0 - CODE_REWARD_AT_MAX) * fraction
    value = CODE_REWARD_AT_MAX - CODE_SLOPE_ABOVE_MAX * (v - config.v_max_kmh)
    return _above_max(value, config)


def angle_reward(alpha_rad: float, config: RewardConfig = DEFAULT_CONFIG) -> float:
    """Eq 3: r_alpha = max(1 - |alpha / alpha_max|, 0), in [0, 1]."""
    alpha = _checked(alpha_rad, 'alpha_rad')
    return max(1.0 - abs(alpha / config.alpha_max_rad), 0.0)


def centering_reward(d_m: float, config: RewardConfig = DEFAULT_CONFIG) -> float:
    """Eq 4: r_d = 1 - |d| / d_max, clamped to [0, 1] beyond d_max."""
    d = _checked(d_m, 'd_m')
    return max(1.0 - abs(d) / config.d_max_m, 0.0)


def speed_reward_sca(v_kmh: float, config: RewardConfig = DEFAULT_CONFIG) -> float:
    """Eq 7 (SCA): v/v_min below v_min, 1 up to v_target, then linearly to 0 at v_max."""
    v = max(_checked(v_kmh, 'v_kmh'), 0.0)
    if v < config.v_min_kmh:
        return v / config.v_min_kmh
    if v <= config.v_target_kmh:
        return 1.0
    return _falling_line(v, config)


def speed_reward_curla(v_kmh: float, config: RewardConfig = DEFAULT_CONFIG) -> float:
    """Eq 8 (CuRLA / One-Fold): 0.5*v/v_min below v_min, rising to 1 at v_target, then falling.

    Between v_min and v_target (`speed_form`): the figure's line 0.5 -> 1 (default) or, as
    printed, 1 - (v_target - v)/(v_target - v_min), which is 0 at v_min (a jump down from
    0.5). Above v_target (`high_form`): the paper's line to 0 at v_max (default) or the
    authors' code's to 0.5 at v_max and on at -0.2 per km/h; above v_max per `above_max`.
    """
    v = max(_checked(v_kmh, 'v_kmh'), 0.0)
    if v < config.v_min_kmh:
        return 0.5 * v / config.v_min_kmh
    if v <= config.v_target_kmh:
        rising = (v - config.v_min_kmh) / (config.v_target_kmh - config.v_min_kmh)
        if config.speed_form is SpeedForm.FIGURE:
            return 0.5 + 0.5 * rising
        return rising  # printed form: 1 - (v_target - v)/(v_target - v_min)
    if config.high_form is HighForm.CODE:
        return _code_falling_line(v, config)
    return _falling_line(v, config)


def collision_penalty(intensity: float) -> float:
    """Eq 9: r_c = max(-1, -log10(max(1, I_c))), in [-1, 0]."""
    value = _checked(intensity, 'intensity')
    return max(-1.0, -math.log10(max(1.0, value)))


def reward_sca(
    alpha_rad: float, d_m: float, v_kmh: float, config: RewardConfig = DEFAULT_CONFIG
) -> float:
    """Eq 1: r = r_alpha * r_d * r_v (SCA, no collision term)."""
    return (
        angle_reward(alpha_rad, config)
        * centering_reward(d_m, config)
        * speed_reward_sca(v_kmh, config)
    )


def reward_curla(
    alpha_rad: float,
    d_m: float,
    v_kmh: float,
    intensity: float,
    penalty: bool = True,
    config: RewardConfig = DEFAULT_CONFIG,
) -> float:
    """Eq 2: r' = r_alpha * r_d * r_v' + r_c; `penalty=False` drops r_c (before the switch)."""
    shaped = (
        angle_reward(alpha_rad, config)
        * centering_reward(d_m, config)
        * speed_reward_curla(v_kmh, config)
    )
    if not penalty:
        _checked(intensity, 'intensity')
        return shaped
    return shaped + collision_penalty(intensity)


def penalises(terminal: Termination | None, mode: TerminalPenalty) -> bool:
    """Whether a step that ends the episode with `terminal` gets the terminal reward.

    Step cap and external abort are truncations (the state is not terminal for the
    learner), so they never get it.
    """
    if terminal is None or not terminal.is_terminal_state:
        return False
    if mode is TerminalPenalty.ALL:
        return True
    if mode is TerminalPenalty.FAILURE:
        return terminal.is_failure
    return False


class StepReward:
    """The per-step reward of one agent for one episode: eq 1 or 2 plus the options.

    Stateful only for `CollisionMode.STICKY`; call `reset()` at every episode start.
    """

    def __init__(
        self,
        kind: RewardKind | str,
        penalty: bool,
        config: RewardConfig = DEFAULT_CONFIG,
    ):
        self.kind = parse_enum(RewardKind, kind)
        self.penalty = bool(penalty) and self.kind is RewardKind.REVISED
        self.config = config
        self._held_intensity = 0.0

    def reset(self) -> None:
        """Forget the sticky intensity (new episode)."""
        self._held_intensity = 0.0

    def effective_intensity(self, intensity: float) -> float:
        """The intensity eq 9 sees this step (updates the sticky value)."""
        value = _checked(intensity, 'intensity')
        if self.config.collision_mode is CollisionMode.PER_STEP:
            return value
        if value > 0.0:
            self._held_intensity = value
        return self._held_intensity

    def __call__(
        self,
        alpha_rad: float,
        d_m: float,
        v_kmh: float,
        intensity: float,
        terminal: Termination | None = None,
    ) -> float:
        """Reward of the transition into a state with these measurements.

        `terminal` is why this state ends the episode (None while it goes on).
        """
        intensity = self.effective_intensity(intensity)
        if penalises(terminal, self.config.terminal):
            return self.config.terminal_reward
        if self.kind is RewardKind.SCA:
            return reward_sca(alpha_rad, d_m, v_kmh, self.config)
        return reward_curla(alpha_rad, d_m, v_kmh, intensity, self.penalty, self.config)
