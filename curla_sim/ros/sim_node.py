"""The sim node: a thin rclpy wrapper around `curla_sim.world.World`.

Lockstep (default): after a reset it publishes step 0, then steps exactly once for each
control whose stamp answers the step it last published, and publishes the next step.
Free run: a wall-clock timer steps the world at `rate_factor` x real time with the latest
control. `python -m curla_sim.ros.sim_node --ros-args -p traffic:=20` starts it alone.
"""

import json
from dataclasses import fields
from enum import Enum

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from curla_sim.configtools import parse_enum
from curla_sim.errors import CurlaSimError
from curla_sim.ros import convert, topics
from curla_sim.ros.common import (
    exit_logger,
    lean_publisher,
    lean_subscription,
    ns_from_stamp,
    run_node,
)
from curla_sim.ros.common import stamp_from_ns as to_stamp
from curla_sim.ros.drops import (
    DropCounter,
    Rejected,
    control_stamp_problem,
    control_values,
    warn_drop,
)
from curla_sim.types import Control, EpisodeConfig
from curla_sim.world import CameraConfig, SimConfig, World


class Mode(Enum):
    """How the sim decides when physics runs."""

    LOCKSTEP = 'lockstep'
    FREE_RUN = 'free_run'


_SIM, _CAM, _EP = SimConfig(), CameraConfig(), EpisodeConfig()
# Fixed at start (they shape the scene); episode parameters apply at the next reset.
STARTUP_PARAMS = {
    'track': _SIM.track, 'control_period': _SIM.control_period, 'substeps': _SIM.substeps,
    'camera_width': _CAM.width, 'camera_height': _CAM.height,
    'segmentation': _SIM.segmentation, 'max_traffic': _SIM.max_traffic,
    'use_brake': _SIM.use_brake, 'publish_chase': False, 'chase_width': 640,
    'chase_height': 360,
}
EPISODE_PARAMS = {f.name: getattr(_EP, f.name) for f in fields(EpisodeConfig)}
RUNTIME_PARAMS = {'mode': Mode.LOCKSTEP.value, 'rate_factor': 1.0}


class SimNode(Node):
    """Publishes camera, odometry, status, collision and /clock; steps on control."""

    def __init__(self, **kwargs):
        super().__init__('curla_sim', **kwargs)
        for name, default in {**STARTUP_PARAMS, **EPISODE_PARAMS, **RUNTIME_PARAMS}.items():
            read_only = name in STARTUP_PARAMS
            self.declare_parameter(name, default, ParameterDescriptor(read_only=read_only))
        p = {name: self.get_parameter(name).value for name in STARTUP_PARAMS}
        self.world = World(SimConfig.from_params(p))
        self._chase = (p['chase_width'], p['chase_height']) if p['publish_chase'] else None
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._pub_image = lean_publisher(self, Image, topics.IMAGE)
        self._pub_info = lean_publisher(self, CameraInfo, topics.CAMERA_INFO)
        self._pub_odom = lean_publisher(self, Odometry, topics.ODOM)
        self._pub_status = lean_publisher(self, JointState, topics.STATUS)
        self._pub_collision = lean_publisher(self, JointState, topics.COLLISION)
        self._pub_clock = lean_publisher(self, Clock, topics.CLOCK)
        self._pub_seg = (lean_publisher(self, Image, topics.SEGMENTATION)
                         if p['segmentation'] else None)
        self._pub_chase = (lean_publisher(self, Image, topics.CHASE_IMAGE)
                           if self._chase else None)
        self._camera_info = convert.camera_info_msg(self.world.config.camera)
        lean_subscription(self, JointState, topics.CONTROL, self._on_control)
        self.create_service(Trigger, topics.SIM_RESET, self._on_reset)

        self._latest = Control()
        self._timer = None
        self.drops = DropCounter()
        self._answered_ns: int | None = None  # stamp of the last control stepped on
        self._apply_mode(parse_enum(Mode, self.get_parameter('mode').value))
        self.get_logger().info(
            f'track {p["track"]} ({self.world.track.length:.0f} m), '
            f'{self.world.config.control_period * 1e3:.0f} ms steps, '
            f'mode {self.get_parameter("mode").value}; waiting for {topics.SIM_RESET}'
        )

    # --- parameters ------------------------------------------------------------------
    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        episode = {f.name: self.get_parameter(f.name).value for f in fields(EpisodeConfig)}
        for param in params:
            if param.name in EPISODE_PARAMS:
                expected = type(EPISODE_PARAMS[param.name])
                value = param.value
                if expected is float and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                is_bool = isinstance(value, bool)
                if not isinstance(value, expected) or (expected is int and is_bool):
                    return SetParametersResult(successful=False, reason=(
                        f'{param.name} must be {expected.__name__}, got {param.value!r}'))
                episode[param.name] = value
            elif param.name == 'mode':
                try:
                    parse_enum(Mode, param.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif param.name == 'rate_factor':
                if not (isinstance(param.value, float) and 0.0 < param.value <= 100.0):
                    return SetParametersResult(
                        successful=False, reason='rate_factor must be a float in (0, 100]')
        try:
            self.world.validate_episode(EpisodeConfig(**episode))
        except CurlaSimError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        for param in params:
            if param.name in ('mode', 'rate_factor'):
                self._apply_mode(parse_enum(Mode,
                    param.value if param.name == 'mode' else self.get_parameter('mode').value),
                    param.value if param.name == 'rate_factor' else None)
        return SetParametersResult(successful=True)

    def _apply_mode(self, mode: Mode, rate_factor: float | None = None) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if mode is Mode.FREE_RUN:
            rate = rate_factor or self.get_parameter('rate_factor').value
            self._timer = self.create_timer(self.world.config.control_period / rate, self._tick)

    def _episode_config(self) -> EpisodeConfig:
        return EpisodeConfig(**{f.name: self.get_parameter(f.name).value
                                for f in fields(EpisodeConfig)})

    # --- callbacks -------------------------------------------------------------------
    def _on_reset(self, request, response):
        try:
            episode = self._episode_config()
            res = self.world.reset(episode)
        except CurlaSimError as exc:
            response.success, response.message = False, str(exc)
            return response
        self._latest = Control()
        self._publish(res)
        response.success = True
        response.message = json.dumps({
            'episode': self.world.episode, 'stamp_ns': res.sim_time_ns,
            'period_ns': self.world.config.control_period_ns,
            'seed': episode.seed, 'traffic': episode.traffic, 'start_s': episode.start_s,
        })
        return response

    def _on_control(self, msg: JointState) -> None:
        free_run = self._timer is not None
        try:
            values = control_values(msg, clamp=free_run)
        except Rejected as exc:
            self._drop(f'control {exc.reason}', str(exc))
            return
        control = Control(values['steer'], values['throttle'], values.get('brake', 0.0))
        if free_run:
            self._latest = control  # the timer steps with the latest control
            return
        last = self.world.last
        stamp_ns = ns_from_stamp(msg.header.stamp)
        problem = control_stamp_problem(stamp_ns, None if last is None else last.sim_time_ns,
                                        self._answered_ns)
        if problem is not None:
            self._drop(f'control {problem}', f'stamped {stamp_ns} ns; the last step is '
                       f'{None if last is None else last.sim_time_ns} ns')
            return
        self._latest, self._answered_ns = control, stamp_ns
        self._publish(self.world.step(control))

    def _tick(self) -> None:
        if self.world.last is None:
            self._publish(self.world.reset(self._episode_config()))
            return
        self._publish(self.world.step(self._latest))

    @property
    def dropped_controls(self) -> int:
        """Controls dropped so far, for any reason (`drops` has them per reason)."""
        return self.drops.total

    def _drop(self, reason: str, detail: str) -> None:
        warn_drop(self.get_logger(), self.drops, reason, detail)

    def _publish(self, res) -> None:
        stamp = to_stamp(res.sim_time_ns)
        # The image goes first: the encoder (another process) starts on it while the rest
        # of the step is published, which takes it off the lockstep critical path.
        self._pub_image.publish(convert.image_msg(stamp, res.image))
        ep = self.world.episode_config
        self._pub_status.publish(convert.status_msg(stamp, res, self.world.episode, ep.eval))
        self._pub_clock.publish(convert.clock_msg(stamp))
        self._pub_collision.publish(convert.collision_msg(stamp, res))
        self._pub_odom.publish(convert.odom_msg(stamp, res))
        self._camera_info.header.stamp = stamp
        self._pub_info.publish(self._camera_info)
        if self._pub_seg is not None and res.segmentation is not None:
            self._pub_seg.publish(convert.image_msg(stamp, res.segmentation))
        if self._pub_chase is not None:
            chase = self.world.render_chase(*self._chase)
            self._pub_chase.publish(convert.image_msg(stamp, chase))

    def destroy_node(self):
        """Log what was dropped; release the PyBullet client with the node."""
        exit_logger(self).info(self.drops.summary())
        self.world.close()
        return super().destroy_node()


def main(args=None):
    """Run the sim node until Ctrl-C."""
    run_node(SimNode, args=args)


if __name__ == '__main__':
    main()
