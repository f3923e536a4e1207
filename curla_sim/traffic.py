"""Non-player cars: lane-following with the Intelligent Driver Model, as pure numpy.

Each car has an arc length s along its lane, a lane, a speed and a small lateral
offset from its lane centre. Every control step the model finds each car's leader (the
nearest car ahead in the same lane, the ego included when it is in that lane) and applies
IDM. The world writes the resulting poses into PyBullet; after a collision it writes the
physical outcome back with `adopt`, and the car steers back to its lane centre.
"""

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TrafficConfig:
    """Traffic defaults: the issue's 30-70 km/h spread and IDM parameters of the literature."""

    min_speed_kmh: float = 30.0
    """Slowest desired speed, km/h."""
    max_speed_kmh: float = 70.0
    """Fastest desired speed, km/h."""
    max_accel: float = 1.5
    """IDM maximum acceleration a, m/s^2."""
    comfort_decel: float = 2.0
    """IDM comfortable deceleration b, m/s^2."""
    time_headway: float = 1.5
    """IDM desired time gap T, s."""
    min_gap: float = 4.0
    """IDM jam distance s0 (bumper to bumper), m."""
    car_length: float = 4.6
    """Length used for bumper-to-bumper gaps, m."""
    spawn_clearance: float = 40.0
    """No car spawns within this distance of the ego along the lap, m."""
    lateral_return: float = 1.0
    """Time constant of the return to the lane centre after a knock, s."""


def idm_accel(v, v0, gap, dv, cfg: TrafficConfig):
    """IDM acceleration (vectorised): speed v, desired v0, gap to leader, closing speed dv."""
    v = np.asarray(v, dtype=float)
    s_star = cfg.min_gap + np.maximum(
        0.0, v * cfg.time_headway + v * dv / (2.0 * np.sqrt(cfg.max_accel * cfg.comfort_decel))
    )
    gap = np.maximum(np.asarray(gap, dtype=float), 0.1)
    return cfg.max_accel * (1.0 - (v / v0) ** 4 - (s_star / gap) ** 2)


class TrafficModel:
    """State and IDM stepping of `n` cars on a loop of `length` with `n_lanes` lanes."""

    def __init__(self, length: float, n_lanes: int, cfg: TrafficConfig | None = None):
        self.length = float(length)
        self.n_lanes = int(n_lanes)
        self.cfg = cfg or TrafficConfig()
        self.s = np.zeros(0)
        self.lane = np.zeros(0, dtype=int)
        self.v = np.zeros(0)
        self.v0 = np.zeros(0)
        self.lateral = np.zeros(0)

    @property
    def count(self) -> int:
        """Number of cars."""
        return len(self.s)

    def spawn(self, n: int, rng: np.random.Generator, ego_s: float) -> None:
        """Spread n cars over the lap in all lanes at varied speeds, clear of the ego."""
        cfg = self.cfg
        free = self.length - 2 * cfg.spawn_clearance
        slots_per_lane = max(1, int(free // (cfg.car_length + 3 * cfg.min_gap)))
        capacity = slots_per_lane * self.n_lanes
        if n > capacity:
            raise ValueError(f'{n} cars do not fit; this track holds at most {capacity}')
        slots = rng.choice(capacity, size=n, replace=False) if n else np.zeros(0, int)
        spacing = free / slots_per_lane
        jitter = rng.uniform(-0.2, 0.2, size=n) * spacing
        along = (slots // self.n_lanes + 0.5) * spacing + jitter
        self.s = (ego_s + cfg.spawn_clearance + along) % self.length
        self.lane = (slots % self.n_lanes).astype(int)
        self.v0 = rng.uniform(cfg.min_speed_kmh, cfg.max_speed_kmh, size=n) / 3.6
        self.v = self.v0.copy()
        self.lateral = np.zeros(n)

    def leaders(self, ego_s: float, ego_lane: int | None, ego_v: float):
        """Per car: gap to the car (or ego) ahead in its lane and that leader's speed."""
        n = self.count
        gap = np.full(n, np.inf)
        lead_v = np.zeros(n)
        others_s = np.concatenate([self.s, [ego_s]]) if ego_lane is not None else self.s
        others_lane = (
            np.concatenate([self.lane, [ego_lane]]) if ego_lane is not None else self.lane
        )
        others_v = np.concatenate([self.v, [ego_v]]) if ego_lane is not None else self.v
        ahead = (others_s[None, :] - self.s[:, None]) % self.length
        same = others_lane[None, :] == self.lane[:, None]
        np.fill_diagonal(same[:, :n], False)
        ahead = np.where(same, ahead, np.inf)
        idx = np.argmin(ahead, axis=1)
        best = ahead[np.arange(n), idx]
        has = np.isfinite(best)
        gap[has] = best[has] - self.cfg.car_length
        lead_v[has] = others_v[idx[has]]
        return gap, lead_v

    def ahead_of(self, ego_s: float, ego_lane: int) -> tuple[float, float]:
        """(bumper-to-bumper gap m, speed m/s) of the nearest car ahead of the ego in its lane.

        (inf, 0.0) without one. A car whose centre is less than half a car length behind the
        ego's counts as ahead with gap 0 (alongside: in contact or about to be).
        """
        in_lane = self.lane == ego_lane
        if not in_lane.any():
            return float('inf'), 0.0
        half = 0.5 * self.cfg.car_length
        rel = np.where(in_lane, (self.s - ego_s + half) % self.length - half, np.inf)
        i = int(np.argmin(rel))
        return max(float(rel[i]) - self.cfg.car_length, 0.0), float(self.v[i])

    def step(self, dt: float, ego_s: float, ego_lane: int | None, ego_v: float) -> None:
        """Advance every car by dt with IDM (semi-implicit Euler, speeds kept >= 0)."""
        if not self.count:
            return
        gap, lead_v = self.leaders(ego_s, ego_lane, ego_v)
        dv = self.v - lead_v
        dv = np.where(np.isfinite(gap), dv, 0.0)
        gap = np.where(np.isfinite(gap), gap, 1e6)
        acc = idm_accel(self.v, self.v0, gap, dv, self.cfg)
        self.v = np.maximum(self.v + acc * dt, 0.0)
        self.s = (self.s + self.v * dt) % self.length
        self.lateral *= np.exp(-dt / self.cfg.lateral_return)

    def adopt(self, i: int, s: float, lateral: float, speed: float) -> None:
        """Take car i's state from physics after a collision (lateral from its lane centre)."""
        self.s[i] = s % self.length
        self.lateral[i] = lateral
        self.v[i] = max(speed, 0.0)
