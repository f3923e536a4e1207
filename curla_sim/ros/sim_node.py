"""The sim node: a thin rclpy wrapper around `curla_sim.world.World`.

Lockstep (default): after a reset it publishes step 0, then steps exactly once for each
control whose stamp answers the step it last published, and publishes the next step.
Free run: a wall-clock timer steps the world at `rate_factor` x real time with the latest
control. `python -m curla_sim.ros.sim_node --ros-args -p traffic:=20` starts it alone.
"""

import json
from dataclasses import dataclass, fields
from enum import Enum

from nav_msgs.msg import Odometry
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState
from std_srvs.srv import Trigger

from curla_sim.config import SimParams
from curla_sim.configtools import check, coerce_fields, field_defaults
from curla_sim.errors import CurlaSimError
from curla_sim.ros import convert, topics
from curla_sim.ros.common import (
    exit_logger,
    lean_publisher,
    lean_subscription,
    ns_from_stamp,
    run_node,
    worker_prefix,
)
from curla_sim.ros.common import stamp_from_ns as to_stamp
from curla_sim.ros.drops import (
    DropCounter,
    Rejected,
    control_stamp_problem,
    control_values,
    warn_drop,
)
from curla_sim.ros.params import config_from_node, declare_config
from curla_sim.types import Control, EpisodeConfig
from curla_sim.world import World


class Mode(Enum):
    """How the sim decides when physics runs."""

    LOCKSTEP = 'lockstep'
    FREE_RUN = 'free_run'


@dataclass(frozen=True)
class RuntimeParams:
    """The sim node's parameters that apply at once.

    The others: start-up ones (SimParams) are fixed, episode ones (EpisodeConfig) apply at
    the next reset.
    """

    mode: Mode = Mode.LOCKSTEP
    """lockstep (step on each control) or free_run (step on a wall-clock timer)."""
    rate_factor: float = 1.0
    """Free run: sim time per wall time."""

    def __post_init__(self):
        coerce_fields(self)
        check(RuntimeParams, [(isinstance(self.rate_factor, float)
                               and 0.0 < self.rate_factor <= 100.0,
                               'rate_factor must be a float in (0, 100]')])


EPISODE_DEFAULTS = field_defaults(EpisodeConfig)


def _has_reader(publisher) -> bool:
    """True if `publisher` exists and has a matched subscription."""
    return publisher is not None and publisher.get_subscription_count() > 0


class SimNode(Node):
    """Publishes camera, odometry, status, collision and /clock; steps on control."""

    def __init__(self, **kwargs):
        super().__init__('curla_sim', **kwargs)
        self._ns = worker_prefix(self)
        # Start-up parameters shape the scene, so they are fixed once it is built.
        p = config_from_node(self, SimParams, read_only=True)
        declare_config(self, EpisodeConfig)
        runtime = config_from_node(self, RuntimeParams)
        self.world = World(p.sim_config())
        self._chase = (p.chase_width, p.chase_height) if p.publish_chase else None
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._pub_image = lean_publisher(self, Image, self.topic(topics.IMAGE))
        self._pub_info = lean_publisher(self, CameraInfo, self.topic(topics.CAMERA_INFO))
        self._pub_odom = lean_publisher(self, Odometry, self.topic(topics.ODOM))
        self._pub_status = lean_publisher(self, JointState, self.topic(topics.STATUS))
        self._pub_collision = lean_publisher(self, JointState, self.topic(topics.COLLISION))
        self._pub_clock = lean_publisher(self, Clock, self.topic(topics.CLOCK))
        self._pub_seg = (lean_publisher(self, Image, self.topic(topics.SEGMENTATION))
                         if p.segmentation else None)
        self._pub_chase = (lean_publisher(self, Image, self.topic(topics.CHASE_IMAGE))
                           if self._chase else None)
        self._camera_info = convert.camera_info_msg(self.world.config.camera)
        lean_subscription(self, JointState, self.topic(topics.CONTROL), self._on_control)
        self.create_service(Trigger, self.topic(topics.SIM_RESET), self._on_reset)

        self._latest = Control()
        self._timer = None
        self.drops = DropCounter()
        self._answered_ns: int | None = None  # stamp of the last control stepped on
        self._apply_mode(runtime)
        self.get_logger().info(
            f'track {p.track} ({self.world.track.length:.0f} m), '
            f'{self.world.config.control_period * 1e3:.0f} ms steps, '
            f'mode {self.get_parameter("mode").value}; '
            f'waiting for {self.topic(topics.SIM_RESET)}'
        )

    def topic(self, name: str) -> str:
        """The worker's own topic or service (`name` under the node's namespace)."""
        return topics.scoped(name, self._ns)

    # --- parameters ------------------------------------------------------------------
    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        episode = {name: self.get_parameter(name).value for name in EPISODE_DEFAULTS}
        runtime = {f.name: self.get_parameter(f.name).value for f in fields(RuntimeParams)}
        for param in params:
            if param.name in EPISODE_DEFAULTS:
                expected = type(EPISODE_DEFAULTS[param.name])
                value = param.value
                if expected is float and isinstance(value, int) and not isinstance(value, bool):
                    value = float(value)
                is_bool = isinstance(value, bool)
                if not isinstance(value, expected) or (expected is int and is_bool):
                    return SetParametersResult(successful=False, reason=(
                        f'{param.name} must be {expected.__name__}, got {param.value!r}'))
                episode[param.name] = value
            elif param.name in runtime:
                runtime[param.name] = param.value
        try:
            self.world.validate_episode(EpisodeConfig(**episode))
            new_runtime = RuntimeParams(**runtime)
        except CurlaSimError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        if any(param.name in runtime for param in params):
            self._apply_mode(new_runtime)
        return SetParametersResult(successful=True)

    def _apply_mode(self, runtime: RuntimeParams) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
            self._timer = None
        if runtime.mode is Mode.FREE_RUN:
            self._timer = self.create_timer(
                self.world.config.control_period / runtime.rate_factor, self._tick)

    def _episode_config(self) -> EpisodeConfig:
        return EpisodeConfig(**{name: self.get_parameter(name).value
                                for name in EPISODE_DEFAULTS})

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
        self._pub_status.publish(convert.status_msg(stamp, res, self.world.episode, ep.evaluation))
        # No node of the lockstep loop reads the other topics: each is built and published
        # only while a reader is matched (a bag recorder, a viewer), so a bare run does not
        # pay for them (about 0.13 ms a step for these four, on the CPU the trainer shares).
        # A reader not yet matched would not have received the message anyway.
        if _has_reader(self._pub_clock):
            self._pub_clock.publish(convert.clock_msg(stamp))
        if _has_reader(self._pub_collision):
            self._pub_collision.publish(convert.collision_msg(stamp, res))
        if _has_reader(self._pub_odom):
            self._pub_odom.publish(convert.odom_msg(stamp, res))
        if _has_reader(self._pub_info):
            self._camera_info.header.stamp = stamp
            self._pub_info.publish(self._camera_info)
        if _has_reader(self._pub_seg) and res.segmentation is not None:
            self._pub_seg.publish(convert.image_msg(stamp, res.segmentation))
        if _has_reader(self._pub_chase):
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
