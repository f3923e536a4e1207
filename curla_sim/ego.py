"""The ego body in PyBullet: reading its state, and driving it with the force model.

Reading is pure: the track projection takes the previous arc length as an explicit hint
and the caller decides whether to keep the answer, so only the world's step and reset
move the hint, never a camera that reads the pose to render.
"""

import math
from collections.abc import Callable
from typing import NamedTuple

import pybullet as pb

from curla_sim.track import Track
from curla_sim.types import Control
from curla_sim.vehicle import PlanarState, VehicleConfig, planar_force, steer_limit


class EgoPose(NamedTuple):
    """Where the ego is (all the cameras need)."""

    x: float
    """World x of the centre, m."""
    y: float
    """World y of the centre, m."""
    yaw: float
    """World yaw, rad."""


class EgoState(NamedTuple):
    """The ego's planar state and its projection onto the track, at one instant."""

    x: float
    """World x of the centre, m."""
    y: float
    """World y of the centre, m."""
    yaw: float
    """World yaw, rad."""
    vx: float
    """World-frame velocity x, m/s."""
    vy: float
    """World-frame velocity y, m/s."""
    speed: float
    """Velocity along the heading, m/s (negative when reversing)."""
    s: float
    """Arc length of the projection onto the reference line, m, in [0, track length)."""
    lateral: float
    """Signed offset from the reference line, m (left positive)."""


def read_pose(call: Callable, body: int) -> EgoPose:
    """The pose of `body`; `call` is PyBullet bound to the world's client."""
    pos, orn = call(pb.getBasePositionAndOrientation, body)
    return EgoPose(pos[0], pos[1], pb.getEulerFromQuaternion(orn)[2])


def read_state(call: Callable, body: int, track: Track, s_hint: float | None) -> EgoState:
    """The state of `body`, projected onto `track` near `s_hint` (see Track.project)."""
    pos, orn = call(pb.getBasePositionAndOrientation, body)
    lin, _ = call(pb.getBaseVelocity, body)
    yaw = pb.getEulerFromQuaternion(orn)[2]
    s, lateral = track.project(pos[0], pos[1], s_hint)
    speed = math.cos(yaw) * lin[0] + math.sin(yaw) * lin[1]
    return EgoState(pos[0], pos[1], yaw, lin[0], lin[1], speed, s, lateral)


def apply_drive(call: Callable, body: int, steer: float, control: Control,
                veh: VehicleConfig) -> None:
    """Apply one substep's force model: tyre, drive and drag forces at the centre of mass.

    `steer` is the rate-limited steer command in [-1, 1]; it scales the speed-dependent
    steering lock. The forces hold until the next stepSimulation.
    """
    pos, orn = call(pb.getBasePositionAndOrientation, body)
    lin, ang = call(pb.getBaseVelocity, body)
    yaw = pb.getEulerFromQuaternion(orn)[2]
    c, s = math.cos(yaw), math.sin(yaw)
    state = PlanarState(c * lin[0] + s * lin[1], -s * lin[0] + c * lin[1], ang[2])
    delta = steer * steer_limit(state.vx, veh)
    f = planar_force(state, delta, control.throttle, control.brake, veh)
    call(pb.applyExternalForce, body, -1,
         [c * f.fx - s * f.fy, s * f.fx + c * f.fy, 0.0], pos, pb.WORLD_FRAME)
    call(pb.applyExternalTorque, body, -1, [0.0, 0.0, f.mz], pb.WORLD_FRAME)
