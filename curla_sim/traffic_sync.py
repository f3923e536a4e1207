"""Traffic in PyBullet: the pure-numpy traffic model's cars written into their bodies.

The model decides where each car goes; this module writes those poses into PyBullet before
the physics runs, and after a collision reads the physical outcome back into the model
(`TrafficModel.adopt`), so a car that was hit moves as the physics says.
"""

import math
from collections.abc import Callable

import numpy as np
import pybullet as pb

from curla_sim.config import SimConfig
from curla_sim.ego import EgoState
from curla_sim.scene import Scene, park_position
from curla_sim.track import Track
from curla_sim.traffic import TrafficModel


class TrafficSync:
    """Keeps `scene.cars[i]` on the model's car i; `call` is PyBullet bound to the client."""

    def __init__(self, call: Callable, scene: Scene, model: TrafficModel, track: Track,
                 config: SimConfig):
        self._call = call
        self._scene = scene
        self._model = model
        self._track = track
        self._config = config
        self._car_index = {body: i for i, body in enumerate(scene.cars)}

    def activate(self, count: int) -> None:
        """Give the first `count` bodies their mass and park the rest (episode start)."""
        call, scene = self._call, self._scene
        for i, car in enumerate(scene.cars):
            # Cars in use skip ground contacts (most of the physics cost): their pose is
            # written every step and their vertical velocity cancels gravity's sag. Parked
            # cars become static (mass 0), which costs the solver nothing.
            if i < count:
                call(pb.changeDynamics, car, -1, mass=self._config.vehicle.mass,
                     localInertiaDiagonal=scene.car_inertia)
            else:
                call(pb.changeDynamics, car, -1, mass=0.0)
                call(pb.resetBasePositionAndOrientation, car,
                     park_position(i, scene.ride_z), [0, 0, 0, 1])
                call(pb.resetBaseVelocity, car, [0, 0, 0], [0, 0, 0])

    def write(self) -> None:
        """Put the model's cars into their bodies with the velocities the model implies."""
        tr, track, call = self._model, self._track, self._call
        if not tr.count:
            return
        lanes = (tr.lane - (track.n_lanes - 1) / 2.0) * track.lane_width
        x, y, h, kappa = track.poses_at(tr.s, lanes + tr.lateral)
        qz, qw = np.sin(h / 2.0), np.cos(h / 2.0)
        vx, vy, wz = tr.v * np.cos(h), tr.v * np.sin(h), tr.v * kappa
        z = self._scene.ride_z
        vz = 9.81 * self._config.control_period / 2.0  # back at ride height after the step
        cars = self._scene.cars
        for i in range(tr.count):
            call(pb.resetBasePositionAndOrientation, cars[i], [x[i], y[i], z],
                 [0.0, 0.0, qz[i], qw[i]])
            call(pb.resetBaseVelocity, cars[i], [vx[i], vy[i], vz], [0.0, 0.0, wz[i]])

    def advance(self, ego: EgoState, contacted) -> None:
        """Step the model one control period around `ego`; adopt the `contacted` bodies."""
        track, model = self._track, self._model
        lanes = [abs(ego.lateral - track.lane_offset(k)) for k in range(track.n_lanes)]
        # The ego leads the nearest lane's traffic; well off the road it leads none.
        ego_lane = int(np.argmin(lanes)) if min(lanes) < track.lane_width * 0.75 else None
        model.step(self._config.control_period, ego.s, ego_lane, max(ego.speed, 0.0))
        for body in contacted:
            i = self._car_index.get(body)
            if i is None or i >= model.count:
                continue
            pos, _ = self._call(pb.getBasePositionAndOrientation, body)
            lin, _ = self._call(pb.getBaseVelocity, body)
            s, lateral = track.project(pos[0], pos[1])
            h = track.heading_at(s)
            lane = int(model.lane[i])
            speed = math.cos(h) * lin[0] + math.sin(h) * lin[1]
            model.adopt(i, s, lateral - track.lane_offset(lane), speed)

