"""Typed values at the boundary of the simulator core (what the Env and the node exchange)."""

import math
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

# Order of the measurement vector the agent sees (paper section 3.1: throttle, steer, speed).
MEASUREMENT_NAMES = ('steer', 'throttle', 'speed_mps')
RANGE_NAMES = ('gap_m', 'closing_mps')
"""The range sensor's two measurements, after MEASUREMENT_NAMES when the agent uses it."""
RANGE_M = 60.0
"""The range sensor's reach, m: a car further ahead reads as none (gap RANGE_M, closing 0)."""


def measurement_names(n: int) -> tuple[str, ...]:
    """The names of an agent's `n` measurements: 3 without the range sensor, 5 with it."""
    if n == len(MEASUREMENT_NAMES):
        return MEASUREMENT_NAMES
    if n == len(MEASUREMENT_NAMES) + len(RANGE_NAMES):
        return MEASUREMENT_NAMES + RANGE_NAMES
    raise ValueError(f'an agent has {len(MEASUREMENT_NAMES)} measurements, or '
                     f'{len(MEASUREMENT_NAMES) + len(RANGE_NAMES)} with the range sensor; '
                     f'got {n}')

V_MAX_KMH = 105.0
"""v_max of the paper's speed rewards (eqs 7-8), km/h: the trainer's reward default and the
agent's speed scale both use it, so it lives here where both packages can see it."""


class Control(NamedTuple):
    """One control command: steer in [-1, 1] (left positive), throttle and brake in [0, 1]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 0.0

    @classmethod
    def from_action(cls, action) -> 'Control':
        """The command of an agent's action (steer, pedal[, brake]): the one mapping of all.

        A pedal >= 0 is the throttle; a negative pedal brakes with its magnitude (an agent
        whose action box reaches below 0: the sim applies the brake only with `use_brake`,
        else the car coasts as with pedal 0, and today's box [0, 1] never brakes). A third
        component is a brake of its own: its positive part brakes (and 0 or below does
        not), on top of a negative pedal's.
        """
        steer, pedal = float(action[0]), float(action[1])
        brake = max(-pedal, 0.0)
        if len(action) > 2:
            brake += max(float(action[2]), 0.0)
        return cls(steer, max(pedal, 0.0), brake)

    @staticmethod
    def brakes(action_low) -> bool:
        """Whether an agent with this action box can brake (`from_action`).

        It can with a pedal reaching below 0 or a third component; the sim must then have
        `use_brake` on.
        """
        return len(action_low) > 2 or float(action_low[1]) < 0.0

    @staticmethod
    def acting_low(action_low) -> tuple[float, ...]:
        """The lowest value of each action component that still changes the command.

        Steer and pedal act over their whole box; a brake component (the third) brakes
        with its positive part only, so anything below 0 is 0. The expected command of a
        clipped Gaussian component is E[clip(a, acting_low, high)] (the agent's evaluation).
        """
        return tuple(float(lo) if k < 2 else max(float(lo), 0.0)
                     for k, lo in enumerate(action_low))

    def sanitized(self) -> tuple['Control', bool]:
        """Clamp to the valid box; NaN/inf become 0. Returns (control, was_changed)."""
        values = []
        changed = False
        for value, low in zip(self, (-1.0, 0.0, 0.0), strict=True):
            v = float(value)
            if not math.isfinite(v):
                v, changed = 0.0, True
            clamped = min(max(v, low), 1.0)
            changed |= clamped != v
            values.append(clamped)
        return Control(*values), changed


@dataclass(frozen=True)
class EpisodeConfig:
    """What the next episode looks like; the trainer sets this before every reset."""

    seed: int = 0
    """Seed of this episode's traffic placement, speeds and any sim-side noise."""
    traffic: int = 0
    """Number of non-player cars (0 .. SimConfig.max_traffic)."""
    start_s: float = 0.0
    """Start position of the ego along its lane, metres of arc length from the lap start."""
    lane: int = 0
    """Ego lane index, 0 = rightmost lane in the driving direction."""
    evaluation: bool = False
    """Evaluation episode flag (echoed in the status so recordings know)."""


@dataclass(frozen=True)
class VehicleStatus:
    """Everything measured about the ego at one step (the Env's `info`, the node's status)."""

    steer: float
    """Applied steer command in [-1, 1]."""
    throttle: float
    """Applied throttle command in [0, 1]."""
    speed_mps: float
    """Speed over ground, m/s (forward positive)."""
    d: float
    """Signed lateral offset from the ego lane centre, m (left of the lane positive)."""
    alpha: float
    """Heading error between the velocity (or yaw when nearly stopped) and the lane, rad."""
    progress: float
    """Arc length of the ego projection along the lap, m, in [0, track length)."""
    laps: float
    """Signed laps driven this episode (1.0 = one lap), robust to reversing."""
    collision_intensity: float
    """Norm of the collision impulse summed over this control step's substeps, N s."""
    collision_other: int
    """Body id of the main other party of the collision, -1 for none."""
    x: float
    """World x position, m."""
    y: float
    """World y position, m."""
    yaw: float
    """World yaw, rad."""
    brake: float = 0.0
    """Applied brake command in [0, 1] (0 unless SimConfig.use_brake)."""
    gap_m: float = RANGE_M
    """The range sensor: bumper-to-bumper gap to the nearest traffic car ahead in the ego's
    episode lane, m, capped at RANGE_M (RANGE_M: none in range)."""
    closing_mps: float = 0.0
    """The range sensor: the ego's speed minus that car's, m/s (0 with none in range)."""

    @property
    def speed_kmh(self) -> float:
        """Speed in km/h, the unit of the paper's rewards."""
        return self.speed_mps * 3.6

    def measurements(self, n: int = len(MEASUREMENT_NAMES)) -> np.ndarray:
        """The agent's `n` measurements in `measurement_names(n)` order."""
        return np.array([getattr(self, name) for name in measurement_names(n)],
                        dtype=np.float32)

    def as_dict(self) -> dict[str, float]:
        """All fields plus speed_kmh as floats (the status message and `info`)."""
        out = {name: float(getattr(self, name)) for name in self.__dataclass_fields__}
        out['speed_kmh'] = self.speed_kmh
        return out


@dataclass
class StepResult:
    """What the world produces after a reset or a control step."""

    step: int
    """Step index within the episode (0 after reset)."""
    sim_time_ns: int
    """Simulation time of this observation, ns (monotonic across episodes: the stamp)."""
    image: np.ndarray
    """Dashboard camera, uint8 (height, width, 3) RGB."""
    status: VehicleStatus
    """Measurements of the ego at this step."""
    segmentation: np.ndarray | None = None
    """Class ids uint8 (height, width) when requested (see curla_sim.world.SegClass)."""
    collision_impulse: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """Summed normal impulse vector on the ego over the step, N s, world frame."""

    def status_values(self, episode: int, is_eval: bool) -> dict[str, float]:
        """The status record of this step (the node's /vehicle/status, field for field)."""
        values = self.status.as_dict()
        values.update(step=float(self.step), episode=float(episode), eval=float(is_eval))
        return values
