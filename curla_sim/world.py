"""The PyBullet driving world: track scene, ego car, traffic, cameras and collision sensor.

`World` is the one simulator core. The gymnasium Env and the ROS sim node both wrap it,
so an in-process run and a graph run step the same code. It owns a private PyBullet
client in DIRECT mode and renders with the TinyRenderer once per control step.
"""

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import pybullet as pb

from curla_sim.errors import ConfigError
from curla_sim.track import LapCounter, Track, get_track, heading_error
from curla_sim.traffic import TrafficConfig, TrafficModel
from curla_sim.types import Control, EpisodeConfig, StepResult, VehicleStatus
from curla_sim.vehicle import PlanarState, VehicleConfig, planar_force, steer_limit


class SegClass(IntEnum):
    """Classes of the segmentation mask (the VAE's optional reconstruction target)."""

    SKY = 0
    GRASS = 1
    ROAD = 2
    MARKING = 3
    VEHICLE = 4
    EGO = 5


@dataclass(frozen=True)
class CameraConfig:
    """The dashboard camera of the reference setup (CARLA RGB camera at x 1.6 m, z 1.7 m)."""

    width: int = 160
    """Image width, px (the paper: 160x80)."""
    height: int = 80
    """Image height, px."""
    forward: float = 1.6
    """Mount point ahead of the car's centre, m."""
    up: float = 1.7
    """Mount height above the road, m."""
    pitch_deg: float = -8.0
    """Downward tilt, degrees (negative looks down), so the road fills the lower image."""
    fov_deg: float = 90.0
    """Horizontal field of view, degrees (CARLA's default)."""
    far: float = 250.0
    """Far clipping plane, m."""

    @property
    def vertical_fov_deg(self) -> float:
        """Vertical field of view, degrees (PyBullet's projection takes this one)."""
        half = math.radians(self.fov_deg) / 2.0
        return math.degrees(2.0 * math.atan(math.tan(half) * self.height / self.width))


@dataclass(frozen=True)
class SimConfig:
    """Everything the world needs; the defaults are the paper's setup (160x80 camera)."""

    track: str = 'highway'
    """Registered layout name (curla_sim.track.track_names()) or path to a YAML track file."""
    control_period: float = 0.05
    """Seconds of sim time per control step (20 Hz)."""
    substeps: int = 5
    """Physics substeps per control step."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Dashboard camera."""
    segmentation: bool = False
    """Also render the segmentation mask every step."""
    max_traffic: int = 30
    """Traffic bodies created up front; an episode may use 0..max_traffic."""
    use_brake: bool = False
    """Accept a brake command (paper: brake off)."""
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    """Ego force model."""
    traffic_model: TrafficConfig = field(default_factory=TrafficConfig)
    """Non-player car behaviour."""

    def __post_init__(self):
        if not (0.0 < self.control_period <= 1.0):
            raise ConfigError(f'control_period must be in (0, 1] s, got {self.control_period}')
        if not (1 <= self.substeps <= 100):
            raise ConfigError(f'substeps must be in 1..100, got {self.substeps}')
        if not (0 <= self.max_traffic <= 60):
            raise ConfigError(f'max_traffic must be in 0..60, got {self.max_traffic}')
        if self.camera.width < 8 or self.camera.height < 8:
            raise ConfigError('camera must be at least 8x8 px')

    @classmethod
    def from_params(cls, p: dict) -> 'SimConfig':
        """From the sim node's start-up parameters (curla.yaml's `curla_sim` section)."""
        defaults, camera = cls(), CameraConfig()
        return cls(
            track=p.get('track', defaults.track),
            control_period=float(p.get('control_period', defaults.control_period)),
            substeps=int(p.get('substeps', defaults.substeps)),
            camera=CameraConfig(width=int(p.get('camera_width', camera.width)),
                                height=int(p.get('camera_height', camera.height))),
            segmentation=bool(p.get('segmentation', defaults.segmentation)),
            max_traffic=int(p.get('max_traffic', defaults.max_traffic)),
            use_brake=bool(p.get('use_brake', defaults.use_brake)),
        )

    @property
    def physics_dt(self) -> float:
        """Length of one physics substep, s."""
        return self.control_period / self.substeps

    @property
    def control_period_ns(self) -> int:
        """Control period in integer nanoseconds (the stamp increment)."""
        return int(round(self.control_period * 1e9))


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


class World:
    """One driving world on a private PyBullet DIRECT client."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config = config or SimConfig()
        self.track = get_track(config.track)
        self._client = pb.connect(pb.DIRECT)
        self._sim_time_ns = 0
        self._episode = -1
        self._build_scene()
        self._traffic = TrafficModel(self.track.length, self.track.n_lanes, config.traffic_model)
        self._episode_cfg = EpisodeConfig()
        self._steer = 0.0
        self._control = Control()
        self._step = 0
        self._laps: LapCounter | None = None
        self._s_hint: float | None = None
        self._last: StepResult | None = None

    # --- construction ----------------------------------------------------------------
    def _call(self, fn, *args, **kwargs):
        return fn(*args, physicsClientId=self._client, **kwargs)

    def _mesh_body(self, verts, idx, colour) -> int:
        normals = [(0.0, 0.0, 1.0)] * len(verts)
        vis = self._call(
            pb.createVisualShape, pb.GEOM_MESH, vertices=verts, indices=idx, normals=normals,
            rgbaColor=colour,
        )
        return self._call(pb.createMultiBody, baseMass=0, baseVisualShapeIndex=vis)

    def _build_scene(self) -> None:
        cfg, track = self.config, self.track
        call = self._call
        call(pb.setGravity, 0, 0, -9.81)
        call(
            pb.setPhysicsEngineParameter, fixedTimeStep=cfg.physics_dt, numSubSteps=1,
            deterministicOverlappingPairs=1,
        )
        plane = call(pb.createCollisionShape, pb.GEOM_PLANE)
        grass = call(pb.createVisualShape, pb.GEOM_BOX, halfExtents=[3000, 3000, 0.01],
                     rgbaColor=_GRASS, visualFramePosition=[0, 0, -0.011])
        self.ground = call(pb.createMultiBody, 0, plane, grass)
        # Frictionless ground: Bullet multiplies frictions, so every ground contact is
        # frictionless and the tyre model alone makes the car's horizontal forces.
        call(pb.changeDynamics, self.ground, -1, lateralFriction=0.0, rollingFriction=0.0,
             spinningFriction=0.0)

        edge = track.half_width
        road = _strip_mesh(track, -edge - _SHOULDER, edge + _SHOULDER,
                           [(0.0, track.length)], 2.0, 0.002)
        self.road = self._mesh_body(*road, _ASPHALT)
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
        self.markings = self._mesh_body(lines_v, lines_i, _WHITE)

        veh = cfg.vehicle
        half = [veh.length / 2, veh.width / 2, veh.height / 2]
        self._ride_z = veh.height / 2 + 0.15
        box = call(pb.createCollisionShape, pb.GEOM_BOX, halfExtents=half)
        # The ego's visual body ends just behind the dashboard camera so the camera never
        # sees its own bonnet; collisions use the full box.
        front = cfg.camera.forward - 0.1
        ego_vis = call(
            pb.createVisualShape, pb.GEOM_BOX, rgbaColor=_EGO_COLOUR,
            halfExtents=[(veh.length / 2 + front) / 2, half[1], half[2]],
            visualFramePosition=[(front - veh.length / 2) / 2, 0, 0],
        )
        inertia_xy = veh.mass / 12.0
        self.ego = call(
            pb.createMultiBody, veh.mass, box, ego_vis, basePosition=[0, 0, self._ride_z],
        )
        call(pb.changeDynamics, self.ego, -1, linearDamping=0.0, angularDamping=0.0,
             lateralFriction=0.5, localInertiaDiagonal=[
                 inertia_xy * (veh.width ** 2 + veh.height ** 2),
                 inertia_xy * (veh.length ** 2 + veh.height ** 2),
                 veh.yaw_inertia])
        self.cars = []
        for i in range(cfg.max_traffic):
            vis = call(pb.createVisualShape, pb.GEOM_BOX, halfExtents=half,
                       rgbaColor=_CAR_COLOURS[i % len(_CAR_COLOURS)])
            body = call(pb.createMultiBody, veh.mass, box, vis,
                        basePosition=self._park_position(i))
            call(pb.changeDynamics, body, -1, linearDamping=0.0, angularDamping=0.0,
                 lateralFriction=0.5)
            call(pb.setCollisionFilterPair, body, self.ground, -1, -1, 0)
            self.cars.append(body)
        self._car_inertia = (call(pb.getDynamicsInfo, self.cars[0], -1)[2]
                             if self.cars else None)
        self._car_index = {body: i for i, body in enumerate(self.cars)}

        lut = np.full(max([self.ego, *self.cars, self.markings]) + 2, SegClass.SKY, np.uint8)
        lut[self.ground] = SegClass.GRASS
        lut[self.road] = SegClass.ROAD
        lut[self.markings] = SegClass.MARKING
        lut[self.cars] = SegClass.VEHICLE
        lut[self.ego] = SegClass.EGO
        self._seg_lut = lut
        cam = cfg.camera
        self._projection = call(
            pb.computeProjectionMatrixFOV, cam.vertical_fov_deg, cam.width / cam.height, 0.1,
            cam.far,
        )
        self._initial_state = call(pb.saveState)

    def _park_position(self, i: int):
        return [_PARK_X - 10.0 * i, _PARK_X, self._ride_z]

    # --- episode ---------------------------------------------------------------------
    @property
    def sim_time_ns(self) -> int:
        """Current sim time, ns."""
        return self._sim_time_ns

    @property
    def episode(self) -> int:
        """Index of the current episode (0 after the first reset)."""
        return self._episode

    @property
    def episode_config(self) -> EpisodeConfig:
        """The configuration the current episode started with."""
        return self._episode_cfg

    @property
    def last(self) -> StepResult | None:
        """The most recent observation (None before the first reset)."""
        return self._last

    def validate_episode(self, ep: EpisodeConfig) -> None:
        """Raise ConfigError, saying what is valid, when an episode config cannot run."""
        if not 0 <= ep.traffic <= self.config.max_traffic:
            raise ConfigError(f'traffic must be in 0..{self.config.max_traffic}, got {ep.traffic}')
        if ep.seed < 0:
            raise ConfigError(f'seed must be >= 0 (a numpy seed), got {ep.seed}')
        if not math.isfinite(ep.start_s):
            raise ConfigError(f'start_s must be finite, got {ep.start_s}')
        self.track.lane_offset(ep.lane)

    def reset(self, episode: EpisodeConfig | None = None) -> StepResult:
        """Start an episode: ego at rest at start_s in its lane, traffic spread by seed."""
        episode = episode or EpisodeConfig()
        self.validate_episode(episode)
        call = self._call
        call(pb.restoreState, self._initial_state)
        if self._last is not None:
            # Every observation gets its own stamp: the reset takes one control period, so
            # step 0 never shares the stamp of the previous episode's last state.
            self._sim_time_ns += self.config.control_period_ns
        self._episode_cfg = episode
        self._episode += 1
        self._step = 0
        self._steer = 0.0
        self._control = Control()
        start_s = episode.start_s % self.track.length
        x, y, h = self.track.pose_at(start_s, self.track.lane_offset(episode.lane))
        call(pb.resetBasePositionAndOrientation, self.ego, [x, y, self._ride_z],
             pb.getQuaternionFromEuler([0, 0, h]))
        call(pb.resetBaseVelocity, self.ego, [0, 0, 0], [0, 0, 0])
        rng = np.random.default_rng(episode.seed)
        try:
            self._traffic.spawn(episode.traffic, rng, start_s)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        for i, car in enumerate(self.cars):
            # Cars in use skip ground contacts (most of the physics cost): their pose is
            # written every step and their vertical velocity cancels gravity's sag. Parked
            # cars become static (mass 0), which costs the solver nothing.
            if i < episode.traffic:
                call(pb.changeDynamics, car, -1, mass=self.config.vehicle.mass,
                     localInertiaDiagonal=self._car_inertia)
            else:
                call(pb.changeDynamics, car, -1, mass=0.0)
                call(pb.resetBasePositionAndOrientation, car, self._park_position(i),
                     [0, 0, 0, 1])
                call(pb.resetBaseVelocity, car, [0, 0, 0], [0, 0, 0])
        self._write_traffic()
        self._laps = LapCounter(self.track.length, start_s)
        self._s_hint = None
        self._last = self._observe(self._ego_kinematics(), np.zeros(3), 0.0, -1)
        return self._last

    # --- stepping --------------------------------------------------------------------
    def step(self, control: Control) -> StepResult:
        """Advance one control period with `control` (sanitised), then observe."""
        if self._last is None:
            raise ConfigError('call reset() before step()')
        cfg, veh = self.config, self.config.vehicle
        control, _ = Control(*control).sanitized()
        if not cfg.use_brake:
            control = control._replace(brake=0.0)
        self._control = control
        max_delta = veh.steer_rate * cfg.control_period
        self._steer += max(-max_delta, min(max_delta, control.steer - self._steer))
        dt = cfg.physics_dt
        call = self._call
        impulse = np.zeros(3)
        per_body: dict[int, float] = {}
        self._write_traffic()
        for _ in range(cfg.substeps):
            pos, orn = call(pb.getBasePositionAndOrientation, self.ego)
            lin, ang = call(pb.getBaseVelocity, self.ego)
            yaw = pb.getEulerFromQuaternion(orn)[2]
            c, s = math.cos(yaw), math.sin(yaw)
            state = PlanarState(c * lin[0] + s * lin[1], -s * lin[0] + c * lin[1], ang[2])
            delta = self._steer * steer_limit(state.vx, veh)
            f = planar_force(state, delta, control.throttle, control.brake, veh)
            call(pb.applyExternalForce, self.ego, -1,
                 [c * f.fx - s * f.fy, s * f.fx + c * f.fy, 0.0], pos, pb.WORLD_FRAME)
            call(pb.applyExternalTorque, self.ego, -1, [0.0, 0.0, f.mz], pb.WORLD_FRAME)
            call(pb.stepSimulation)
            for cp in call(pb.getContactPoints, bodyA=self.ego):
                other = cp[2]
                if other == self.ground or cp[9] <= 0.0:
                    continue
                j = cp[9] * dt
                impulse += np.asarray(cp[7]) * j
                per_body[other] = per_body.get(other, 0.0) + j
        self._sim_time_ns += cfg.control_period_ns
        self._step += 1
        other = max(per_body, key=per_body.get) if per_body else -1
        ego = self._ego_kinematics()
        self._advance_traffic(ego, per_body)
        self._last = self._observe(ego, impulse, float(np.linalg.norm(impulse)), other)
        return self._last

    def _ego_kinematics(self):
        pos, orn = self._call(pb.getBasePositionAndOrientation, self.ego)
        lin, _ = self._call(pb.getBaseVelocity, self.ego)
        yaw = pb.getEulerFromQuaternion(orn)[2]
        s, lateral = self.track.project(pos[0], pos[1], self._s_hint)
        self._s_hint = s
        speed = math.cos(yaw) * lin[0] + math.sin(yaw) * lin[1]
        return pos, yaw, lin, s, lateral, speed

    def _advance_traffic(self, ego, contacted) -> None:
        _, _, _, ego_s, ego_lat, ego_speed = ego
        lanes = [abs(ego_lat - self.track.lane_offset(k)) for k in range(self.track.n_lanes)]
        ego_lane = int(np.argmin(lanes)) if min(lanes) < self.track.lane_width * 0.75 else None
        self._traffic.step(self.config.control_period, ego_s, ego_lane, max(ego_speed, 0.0))
        for body in contacted:
            i = self._car_index.get(body)
            if i is None or i >= self._traffic.count:
                continue
            pos, _ = self._call(pb.getBasePositionAndOrientation, body)
            lin, _ = self._call(pb.getBaseVelocity, body)
            s, lateral = self.track.project(pos[0], pos[1])
            h = self.track.heading_at(s)
            lane = int(self._traffic.lane[i])
            speed = math.cos(h) * lin[0] + math.sin(h) * lin[1]
            self._traffic.adopt(i, s, lateral - self.track.lane_offset(lane), speed)

    def _write_traffic(self) -> None:
        tr, track, call = self._traffic, self.track, self._call
        if not tr.count:
            return
        lanes = (tr.lane - (track.n_lanes - 1) / 2.0) * track.lane_width
        x, y, h, kappa = track.poses_at(tr.s, lanes + tr.lateral)
        qz, qw = np.sin(h / 2.0), np.cos(h / 2.0)
        vx, vy, wz = tr.v * np.cos(h), tr.v * np.sin(h), tr.v * kappa
        z = self._ride_z
        vz = 9.81 * self.config.control_period / 2.0  # back at ride height after the step
        for i in range(tr.count):
            call(pb.resetBasePositionAndOrientation, self.cars[i], [x[i], y[i], z],
                 [0.0, 0.0, qz[i], qw[i]])
            call(pb.resetBaseVelocity, self.cars[i], [vx[i], vy[i], vz], [0.0, 0.0, wz[i]])

    # --- observation -----------------------------------------------------------------
    def _observe(self, ego, impulse: np.ndarray, intensity: float, other: int) -> StepResult:
        pos, yaw, lin, s, lateral, speed = ego
        lane_heading = self.track.heading_at(s)
        moving = math.hypot(lin[0], lin[1]) > 0.5
        direction = math.atan2(lin[1], lin[0]) if moving else yaw
        laps = self._laps.update(s)
        status = VehicleStatus(
            steer=self._steer, throttle=self._control.throttle, speed_mps=speed,
            d=lateral - self.track.lane_offset(self._episode_cfg.lane),
            alpha=heading_error(direction, lane_heading), progress=s, laps=laps,
            collision_intensity=intensity, collision_other=other,
            x=pos[0], y=pos[1], yaw=yaw, brake=self._control.brake,
        )
        image, seg = self._render_dashboard(pos, yaw)
        return StepResult(
            step=self._step, sim_time_ns=self._sim_time_ns, image=image, status=status,
            segmentation=seg, collision_impulse=impulse,
        )

    def _render(self, width, height, eye, target, projection, segmentation: bool):
        view = pb.computeViewMatrix(eye, target, [0, 0, 1])
        flags = 0 if segmentation else pb.ER_NO_SEGMENTATION_MASK
        _, _, rgba, _, seg = self._call(
            pb.getCameraImage, width, height, view, projection, renderer=pb.ER_TINY_RENDERER,
            flags=flags, shadow=0,
        )
        rgb = np.ascontiguousarray(np.asarray(rgba, np.uint8).reshape(height, width, 4)[..., :3])
        if not segmentation:
            return rgb, None
        ids = np.asarray(seg, np.int64).reshape(height, width) & ((1 << 24) - 1)
        ids = np.where(ids < 0, len(self._seg_lut) - 1, ids)  # background -> SKY
        return rgb, self._seg_lut[np.minimum(ids, len(self._seg_lut) - 1)]

    def _render_dashboard(self, pos, yaw):
        cam = self.config.camera
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [pos[0] + cam.forward * c, pos[1] + cam.forward * s, cam.up]
        pitch = math.radians(cam.pitch_deg)
        target = [eye[0] + c * math.cos(pitch), eye[1] + s * math.cos(pitch),
                  eye[2] + math.sin(pitch)]
        return self._render(cam.width, cam.height, eye, target, self._projection,
                            self.config.segmentation)

    def render_camera_only(self) -> np.ndarray:
        """Render the dashboard view of the current state (the bare render, for benchmarks)."""
        pos, yaw, *_ = self._ego_kinematics()
        return self._render_dashboard(pos, yaw)[0]

    def render_chase(self, width: int = 640, height: int = 360) -> np.ndarray:
        """A chase view from behind and above the ego, for videos and snapshots."""
        pos, yaw, *_ = self._ego_kinematics()
        c, s = math.cos(yaw), math.sin(yaw)
        eye = [pos[0] - 9.0 * c, pos[1] - 9.0 * s, 4.0]
        target = [pos[0] + 6.0 * c, pos[1] + 6.0 * s, 1.0]
        proj = pb.computeProjectionMatrixFOV(50.0, width / height, 0.1, 400.0)
        return self._render(width, height, eye, target, proj, False)[0]

    def close(self) -> None:
        """Disconnect the PyBullet client (idempotent)."""
        # A bad track raises in __init__ before the client exists; __del__ still runs.
        if getattr(self, '_client', None) is not None and self._client >= 0:
            try:
                pb.disconnect(physicsClientId=self._client)
            except pb.error:
                pass
            self._client = -1

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        self.close()
