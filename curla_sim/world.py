"""The PyBullet driving world: the orchestrator of scene, ego, traffic, cameras and contacts.

`World` is the one simulator core. The gymnasium Env and the ROS sim node both wrap it,
so an in-process run and a graph run step the same code. It owns a private PyBullet
client in DIRECT mode and renders with the TinyRenderer once per control step. Each
physical concern has a module of its own (as f1tenth_gym splits its simulator):
`scene` builds the bodies, `ego` reads and drives the ego car, `traffic_sync` moves the
traffic bodies, `contacts` sums the collision impulse and `camera` renders; this class
only sequences them into reset, step and observe.
"""

import math

import numpy as np
import pybullet as pb

from curla_sim.camera import CameraConfig, Cameras, SegClass
from curla_sim.config import SimConfig
from curla_sim.contacts import ContactSum
from curla_sim.ego import EgoState, apply_drive, read_pose, read_state
from curla_sim.errors import ConfigError
from curla_sim.scene import build_scene
from curla_sim.track import LapCounter, get_track, heading_error
from curla_sim.traffic import TrafficModel
from curla_sim.traffic_sync import TrafficSync
from curla_sim.types import RANGE_M, Control, EpisodeConfig, StepResult, VehicleStatus

# CameraConfig and SegClass are part of this module's API (other packages import them here).
__all__ = ['CameraConfig', 'SegClass', 'SimConfig', 'World']


class World:
    """One driving world on a private PyBullet DIRECT client."""

    def __init__(self, config: SimConfig | None = None):
        self.config = config = config or SimConfig()
        self.track = get_track(config.track)
        self._client = pb.connect(pb.DIRECT)
        self._sim_time_ns = 0
        self._episode = -1
        self.scene = scene = build_scene(self._call, config, self.track)
        self.ground, self.road, self.markings = scene.ground, scene.road, scene.markings
        self.ego, self.cars = scene.ego, scene.cars
        self._cameras = Cameras(self._call, config.camera, config.segmentation, scene.seg_lut)
        self._initial_state = self._call(pb.saveState)
        self._traffic = TrafficModel(self.track.length, self.track.n_lanes, config.traffic_model)
        self._sync = TrafficSync(self._call, scene, self._traffic, self.track, config)
        self._episode_cfg = EpisodeConfig()
        self._steer = 0.0
        self._control = Control()
        self._step = 0
        self._laps: LapCounter | None = None
        self._s_hint: float | None = None
        self._last: StepResult | None = None

    def _call(self, fn, *args, **kwargs):
        return fn(*args, physicsClientId=self._client, **kwargs)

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
        call(pb.resetBasePositionAndOrientation, self.ego, [x, y, self.scene.ride_z],
             pb.getQuaternionFromEuler([0, 0, h]))
        call(pb.resetBaseVelocity, self.ego, [0, 0, 0], [0, 0, 0])
        rng = np.random.default_rng(episode.seed)
        try:
            self._traffic.spawn(episode.traffic, rng, start_s)
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
        self._sync.activate(episode.traffic)
        self._sync.write()
        self._laps = LapCounter(self.track.length, start_s)
        self._s_hint = None
        self._last = self._observe(self._sense(), np.zeros(3), 0.0, -1)
        return self._last

    def car_lane(self, body: int) -> int | None:
        """The lane of this episode's traffic car with PyBullet id `body`, else None.

        None also for a collision's other party that is no car of this episode.
        """
        if body not in self.cars[:self._traffic.count]:
            return None
        return int(self._traffic.lane[self.cars.index(body)])

    def place_car(self, i: int, s: float, lane: int = 0, speed_mps: float = 0.0) -> None:
        """Set traffic car `i` of this episode by hand (a scene for a test or a benchmark).

        It is at arc length `s` m in `lane`, at `speed_mps` and wanting to keep that speed,
        from the next `step` on; the traffic model drives it from there.
        """
        traffic = self._traffic
        if not 0 <= i < traffic.count:
            raise ConfigError(f'car {i}: this episode has {traffic.count} traffic cars')
        if not 0 <= lane < traffic.n_lanes:
            raise ConfigError(f'lane {lane}: the track has {traffic.n_lanes} lanes')
        if not (math.isfinite(s) and math.isfinite(speed_mps) and speed_mps >= 0.0):
            raise ConfigError(f'place_car needs a finite s and speed >= 0, got {s}, '
                              f'{speed_mps}')
        traffic.lane[i] = lane
        traffic.v0[i] = max(speed_mps, 1e-3)  # the model's desired speed must be > 0
        traffic.adopt(i, s=s, lateral=0.0, speed=speed_mps)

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
        contacts = ContactSum(self.ground, cfg.physics_dt)
        self._sync.write()
        for _ in range(cfg.substeps):
            apply_drive(self._call, self.ego, self._steer, control, veh)
            self._call(pb.stepSimulation)
            contacts.add(self._call(pb.getContactPoints, bodyA=self.ego))
        self._sim_time_ns += cfg.control_period_ns
        self._step += 1
        ego = self._sense()
        self._sync.advance(ego, contacts.per_body)
        self._last = self._observe(ego, contacts.impulse, contacts.intensity,
                                   contacts.main_other)
        return self._last

    def _sense(self) -> EgoState:
        """Read the ego and move the projection hint along: only reset and step call this."""
        ego = read_state(self._call, self.ego, self.track, self._s_hint)
        self._s_hint = ego.s
        return ego

    # --- observation -----------------------------------------------------------------
    def _observe(self, ego: EgoState, impulse: np.ndarray, intensity: float,
                 other: int) -> StepResult:
        lane_heading = self.track.heading_at(ego.s)
        moving = math.hypot(ego.vx, ego.vy) > 0.5
        direction = math.atan2(ego.vy, ego.vx) if moving else ego.yaw
        laps = self._laps.update(ego.s)
        gap, lead_v = self._traffic.ahead_of(ego.s, self._episode_cfg.lane)
        in_range = gap < RANGE_M
        status = VehicleStatus(
            steer=self._steer, throttle=self._control.throttle, speed_mps=ego.speed,
            d=ego.lateral - self.track.lane_offset(self._episode_cfg.lane),
            alpha=heading_error(direction, lane_heading), progress=ego.s, laps=laps,
            collision_intensity=intensity, collision_other=other,
            x=ego.x, y=ego.y, yaw=ego.yaw, brake=self._control.brake,
            gap_m=gap if in_range else RANGE_M,
            closing_mps=ego.speed - lead_v if in_range else 0.0,
        )
        image, seg = self._cameras.dashboard(ego.x, ego.y, ego.yaw)
        return StepResult(
            step=self._step, sim_time_ns=self._sim_time_ns, image=image, status=status,
            segmentation=seg, collision_impulse=impulse,
        )

    def render_camera_only(self) -> np.ndarray:
        """Render the dashboard view of the current state (the bare render, for benchmarks)."""
        return self._cameras.dashboard(*read_pose(self._call, self.ego))[0]

    def render_chase(self, width: int = 640, height: int = 360) -> np.ndarray:
        """A chase view from behind and above the ego, for videos and snapshots.

        Pure: it changes neither the physics nor the next observation.
        """
        return self._cameras.chase(*read_pose(self._call, self.ego), width, height)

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
