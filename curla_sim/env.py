"""`CuRLA-Lap-v0`: the driving world as a gymnasium Env (no ROS).

Observation: a dict with the dashboard `image` (80x160x3 uint8) and `measurements`
(steer, throttle, speed m/s). Action: [steer in -1..1, throttle in 0..1] (plus brake in
0..1 when `use_brake`). `info` carries d, alpha, speed_kmh, progress, laps and the
collision. The paper's rewards and episode rules live in `curla_trainer`; pass them in as
`reward_fn` / `terminate_fn`, or use the defaults: reward 0 and termination when the car is
more than `max_offset` m from its lane centre (the paper's |d| > 3 m).
"""

import os
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from curla_sim.track import DEFAULT_TRACK
from curla_sim.types import Control, EpisodeConfig, StepResult, VehicleStatus
from curla_sim.world import CameraConfig, SimConfig, World

MAX_SPEED_MPS = 100.0


class CuRLALapEnv(gym.Env):
    """Drive laps of a track; see the module docstring for the spaces.

    `track` is a registered layout name or the path of a YAML track file (docs/tracks.md).
    """

    metadata = {'render_modes': ['rgb_array'], 'render_fps': 20}

    def __init__(
        self,
        track: str | os.PathLike = DEFAULT_TRACK,
        traffic: int = 0,
        seed: int | None = None,
        camera_size: tuple[int, int] = (160, 80),
        segmentation: bool = False,
        use_brake: bool = False,
        max_offset: float = 3.0,
        reward_fn: Callable[[VehicleStatus], float] | None = None,
        terminate_fn: Callable[[VehicleStatus], bool] | None = None,
        render_mode: str | None = 'rgb_array',
        sim_config: SimConfig | None = None,
    ):
        width, height = camera_size
        self.sim_config = sim_config or SimConfig(
            track=os.fspath(track), camera=CameraConfig(width=width, height=height),
            segmentation=segmentation, use_brake=use_brake,
        )
        self.world = World(self.sim_config)
        self.traffic = int(traffic)
        self.max_offset = float(max_offset)
        self.reward_fn = reward_fn
        self.terminate_fn = terminate_fn
        self.render_mode = render_mode
        self._default_seed = seed
        cam = self.sim_config.camera
        self.observation_space = spaces.Dict({
            'image': spaces.Box(0, 255, (cam.height, cam.width, 3), np.uint8),
            'measurements': spaces.Box(
                np.array([-1.0, 0.0, -MAX_SPEED_MPS], np.float32),
                np.array([1.0, 1.0, MAX_SPEED_MPS], np.float32),
            ),
        })
        n = 3 if self.sim_config.use_brake else 2
        self.action_space = spaces.Box(
            np.array([-1.0, 0.0, 0.0][:n], np.float32), np.ones(n, np.float32)
        )
        self._last: StepResult | None = None

    def _obs(self, res: StepResult) -> dict:
        m = res.status.measurements()
        m[2] = np.clip(m[2], -MAX_SPEED_MPS, MAX_SPEED_MPS)
        return {'image': res.image, 'measurements': m}

    def _info(self, res: StepResult) -> dict:
        info = res.status.as_dict()
        info['step'] = res.step
        info['episode_time'] = res.step * self.sim_config.control_period
        return info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Options: traffic, start_s, lane, evaluation (EpisodeConfig fields)."""
        super().reset(seed=seed)
        if seed is None:
            seed = self._default_seed if self._last is None else None
        if seed is None:
            seed = int(self.np_random.integers(0, 2**31 - 1))
        opts = {'traffic': self.traffic, **(options or {})}
        self._last = self.world.reset(EpisodeConfig(seed=int(seed), **opts))
        return self._obs(self._last), self._info(self._last)

    def step(self, action):
        """Apply one action for one control period (0.05 s by default)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        self._last = res = self.world.step(Control(*a[:3]))
        status = res.status
        reward = float(self.reward_fn(status)) if self.reward_fn else 0.0
        if self.terminate_fn is not None:
            terminated = bool(self.terminate_fn(status))
        else:
            terminated = abs(status.d) > self.max_offset
        return self._obs(res), reward, terminated, False, self._info(res)

    def render(self):
        """The chase view (rgb_array)."""
        return self.world.render_chase()

    def close(self):
        """Release the PyBullet client."""
        self.world.close()
