"""The collision sensor: PyBullet contact points summed into one impulse per control step.

A control step runs several physics substeps and a collision lasts a few of them, so the
sensor integrates the normal force of every substep's contacts into an impulse (N s),
as CARLA's collision sensor does (its normal_impulse); the episode rules threshold it.
"""

from typing import NamedTuple

import numpy as np


class ContactPoint(NamedTuple):
    """One entry of `pybullet.getContactPoints`, in its order (the PyBullet quickstart guide)."""

    contact_flag: int
    """contactFlag (reserved)."""
    body_a: int
    """bodyUniqueIdA: the body the query asked about."""
    body_b: int
    """bodyUniqueIdB: the body it touches."""
    link_a: int
    """linkIndexA, -1 for the base."""
    link_b: int
    """linkIndexB, -1 for the base."""
    position_on_a: tuple
    """positionOnA, world frame, m."""
    position_on_b: tuple
    """positionOnB, world frame, m."""
    normal_on_b: tuple
    """contactNormalOnB: unit normal from B towards A, world frame."""
    distance: float
    """contactDistance, m (negative: penetration)."""
    normal_force: float
    """normalForce applied during the last stepSimulation, N."""
    lateral_friction_1: float
    """lateralFriction1, N."""
    lateral_friction_dir_1: tuple
    """lateralFrictionDir1, world frame."""
    lateral_friction_2: float
    """lateralFriction2, N."""
    lateral_friction_dir_2: tuple
    """lateralFrictionDir2, world frame."""


class ContactSum:
    """Normal impulses on one body over one control step, by the other body.

    Contacts with `ignore` (the ground, which carries the car's weight) are not collisions.
    """

    def __init__(self, ignore: int, dt: float):
        self._ignore = ignore
        self._dt = dt
        self.impulse = np.zeros(3)
        """Summed impulse vector on the body, N s, world frame."""
        self.per_body: dict[int, float] = {}
        """Impulse magnitude by other body id, in the order the bodies were first touched."""

    def add(self, points) -> None:
        """Add one substep's `getContactPoints(bodyA=body)`; body A is the sensed body."""
        for cp in map(ContactPoint._make, points):
            # Points within the contact margin that push nothing carry no impulse.
            if cp.body_b == self._ignore or cp.normal_force <= 0.0:
                continue
            j = cp.normal_force * self._dt
            self.impulse += np.asarray(cp.normal_on_b) * j
            self.per_body[cp.body_b] = self.per_body.get(cp.body_b, 0.0) + j

    @property
    def intensity(self) -> float:
        """Norm of the summed impulse, N s (0 without a collision)."""
        return float(np.linalg.norm(self.impulse))

    @property
    def main_other(self) -> int:
        """Body id that took the largest impulse, -1 for none."""
        return max(self.per_body, key=self.per_body.get) if self.per_body else -1
