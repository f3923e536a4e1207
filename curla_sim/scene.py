"""The static scene of one world: ground, road, lane markings, the ego body and traffic bodies.

Built once per `World`; episodes restore the state saved after it rather than rebuilding.
The creation order fixes PyBullet's body ids, which the segmentation table, the
collision sensor's `collision_other` and the recorded runs all depend on, so it must stay.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pybullet as pb

from curla_sim.camera import SegClass
from curla_sim.config import SimConfig
from curla_sim.track import Track

_ASPHALT = (0.33, 0.33, 0.35, 1.0)
_GRASS = (0.30, 0.52, 0.25, 1.0)
_WHITE = (0.95, 0.95, 0.92, 1.0)
_EGO_COLOUR = (0.8, 0.1, 0.1, 1.0)
_CAR_COLOURS = (
    (0.15, 0.25, 0.75, 1), (0.9, 0.75, 0.1, 1), (0.2, 0.2, 0.2, 1), (0.85, 0.85, 0.85, 1),
    (0.1, 0.55, 0.55, 1), (0.55, 0.2, 0.6, 1), (0.9, 0.45, 0.1, 1),
)
_SHOULDER = 1.0
_LINE_WIDTH = 0.25
_DASH, _GAP = 3.0, 9.0
_PARK_X = -5000.0


@dataclass(frozen=True)
class Scene:
    """Body ids and fixed quantities of a built scene."""

    ground: int
    road: int
    markings: int
    ego: int
    cars: list[int]
    """Traffic bodies, max_traffic of them; car i is the traffic model's car i."""
    ride_z: float
    """Height of a car's centre when its wheels touch the road, m."""
    car_inertia: tuple | None
    """A traffic car's local inertia diagonal (restored when a parked car is used again)."""
    seg_lut: np.ndarray
    """SegClass of each body id; the last entry is SKY and stands for any other id."""


def park_position(i: int, ride_z: float) -> list[float]:
    """Where unused traffic car i waits: far off the track, out of every camera's view."""
    return [_PARK_X - 10.0 * i, _PARK_X, ride_z]


def build_scene(call: Callable, config: SimConfig, track: Track) -> Scene:
    """Create every body of the world; `call` is PyBullet bound to the world's client."""
    call(pb.setGravity, 0, 0, -9.81)
    call(
        pb.setPhysicsEngineParameter, fixedTimeStep=config.physics_dt, numSubSteps=1,
        deterministicOverlappingPairs=1,
    )
    plane = call(pb.createCollisionShape, pb.GEOM_PLANE)
    grass = call(pb.createVisualShape, pb.GEOM_BOX, halfExtents=[3000, 3000, 0.01],
                 rgbaColor=_GRASS, visualFramePosition=[0, 0, -0.011])
    ground = call(pb.createMultiBody, 0, plane, grass)
    # Frictionless ground: Bullet multiplies frictions, so every ground contact is
    # frictionless and the tyre model alone makes the car's horizontal forces.
    call(pb.changeDynamics, ground, -1, lateralFriction=0.0, rollingFriction=0.0,
         spinningFriction=0.0)
    road, markings = _road_bodies(call, track)
    ego, cars, ride_z = _car_bodies(call, config, ground)
    car_inertia = call(pb.getDynamicsInfo, cars[0], -1)[2] if cars else None

    # Two entries past the largest id: ids the table does not know clip to the last, SKY.
    lut = np.full(max([ego, *cars, markings]) + 2, SegClass.SKY, np.uint8)
    lut[ground] = SegClass.GRASS
    lut[road] = SegClass.ROAD
    lut[markings] = SegClass.MARKING
    lut[cars] = SegClass.VEHICLE
    lut[ego] = SegClass.EGO
    return Scene(ground, road, markings, ego, cars, ride_z, car_inertia, lut)


def _road_bodies(call: Callable, track: Track) -> tuple[int, int]:
    """The asphalt band with its shoulders, and one body for all lane markings."""
    edge = track.half_width
    road = _strip_mesh(track, -edge - _SHOULDER, edge + _SHOULDER,
                       [(0.0, track.length)], 2.0, 0.002)
    road_body = _mesh_body(call, *road, _ASPHALT)
    lines_v, lines_i = [], []
    for lat in (-edge, edge):
        v, i = _strip_mesh(track, lat - _LINE_WIDTH / 2, lat + _LINE_WIDTH / 2,
                           [(0.0, track.length)], 2.0, 0.006)
        lines_i += [k + len(lines_v) for k in i]
        lines_v += v
    dashes = [(s, s + _DASH) for s in np.arange(0.0, track.length - _DASH, _DASH + _GAP)]
    for lane in range(1, track.n_lanes):
        lat = track.lane_offset(lane) - track.lane_width / 2
        v, i = _strip_mesh(track, lat - _LINE_WIDTH / 2, lat + _LINE_WIDTH / 2, dashes,
                           _DASH, 0.006)
        lines_i += [k + len(lines_v) for k in i]
        lines_v += v
    return road_body, _mesh_body(call, lines_v, lines_i, _WHITE)


def _car_bodies(call: Callable, config: SimConfig, ground: int):
    """(ego, traffic cars, ride height): boxes of the vehicle's size, cars parked."""
    veh = config.vehicle
    half = [veh.length / 2, veh.width / 2, veh.height / 2]
    ride_z = veh.height / 2 + 0.15
    box = call(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=half)
    # The ego's visual body ends just behind the dashboard camera so the camera never
    # sees its own bonnet; collisions use the full box.
    front = config.camera.forward - 0.1
    ego_vis = call(
        pb.createVisualShape, pb.GEOM_BOX, rgbaColor=_EGO_COLOUR,
        halfExtents=[(veh.length / 2 + front) / 2, half[1], half[2]],
        visualFramePosition=[(front - veh.length / 2) / 2, 0, 0],
    )
    inertia_xy = veh.mass / 12.0
    ego = call(pb.createMultiBody, veh.mass, box, ego_vis, basePosition=[0, 0, ride_z])
    call(pb.changeDynamics, ego, -1, linearDamping=0.0, angularDamping=0.0,
         lateralFriction=0.5, localInertiaDiagonal=[
             inertia_xy * (veh.width ** 2 + veh.height ** 2),
             inertia_xy * (veh.length ** 2 + veh.height ** 2),
             veh.yaw_inertia])
    cars = []
    for i in range(config.max_traffic):
        vis = call(pb.createVisualShape, pb.GEOM_BOX, halfExtents=half,
                   rgbaColor=_CAR_COLOURS[i % len(_CAR_COLOURS)])
        body = call(pb.createMultiBody, veh.mass, box, vis,
                    basePosition=park_position(i, ride_z))
        call(pb.changeDynamics, body, -1, linearDamping=0.0, angularDamping=0.0,
             lateralFriction=0.5)
        # Traffic poses are written every step, so ground contacts would be pure cost.
        call(pb.setCollisionFilterPair, body, ground, -1, -1, 0)
        cars.append(body)
    return ego, cars, ride_z


def _mesh_body(call: Callable, verts, idx, colour) -> int:
    """A static, visual-only body (road and markings are drawn, never collided with)."""
    normals = [(0.0, 0.0, 1.0)] * len(verts)
    vis = call(
        pb.createVisualShape, pb.GEOM_MESH, vertices=verts, indices=idx, normals=normals,
        rgbaColor=colour,
    )
    return call(pb.createMultiBody, baseMass=0, baseVisualShapeIndex=vis)


def _strip_mesh(track: Track, lat_lo: float, lat_hi: float, s_ranges, step: float, z: float):
    """Triangles of the band lat_lo..lat_hi over the given arc-length ranges."""
    verts, idx = [], []
    for s0, s1 in s_ranges:
        n = max(1, int(math.ceil((s1 - s0) / step)))
        base = len(verts)
        for k in range(n + 1):
            s = s0 + (s1 - s0) * k / n
            for lat in (lat_lo, lat_hi):
                x, y = track.point_at(s, lat)
                verts.append((x, y, z))
        for k in range(n):
            a = base + 2 * k
            idx += [a, a + 2, a + 1, a + 1, a + 2, a + 3]
    return verts, idx
