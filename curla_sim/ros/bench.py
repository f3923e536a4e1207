"""`curla sim bench --ros`: the sim node in a child process, a trivial controller here."""

import time

import rclpy
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger

from curla_sim.bench import inprocess_loop, make_world
from curla_sim.driver import ScriptedDriver
from curla_sim.ros import topics
from curla_sim.ros.common import (
    lean_publisher,
    lean_subscription,
    make_executor,
    ns_from_stamp,
    python_module_command,
    reset_until_observed,
    spin_until,
    values_of,
)
from curla_sim.ros.convert import control_msg
from curla_sim.ros.join import StampJoin
from curla_sim.ros.procs import NodeProcess
from curla_sim.track import DEFAULT_TRACK, get_track
from curla_sim.types import VehicleStatus


class Controller(Node):
    """Answers every step (image and status joined on the stamp) with the driver's control."""

    def __init__(self, driver: ScriptedDriver, **kwargs):
        super().__init__('curla_bench_controller', **kwargs)
        self.driver = driver
        self.steps = 0
        self._join = StampJoin(('image', 'status'))
        self._pub = lean_publisher(self, JointState, topics.CONTROL)
        lean_subscription(self, Image, topics.IMAGE, self._on_image)
        lean_subscription(self, JointState, topics.STATUS, self._on_status)
        self.reset_client = self.create_client(Trigger, topics.SIM_RESET)

    def _on_image(self, msg: Image) -> None:
        self._put(msg.header.stamp, 'image', msg)

    def _on_status(self, msg: JointState) -> None:
        self._put(msg.header.stamp, 'status', msg)

    def _put(self, stamp, part: str, msg) -> None:
        parts = self._join.put(ns_from_stamp(stamp), part, msg, now=time.monotonic())
        if parts is None:
            return
        status_msg = parts['status']
        values = values_of(status_msg)
        status = VehicleStatus(**{k: values[k] for k in VehicleStatus.__dataclass_fields__})
        control = self.driver.act(status)
        self.steps += 1
        self._pub.publish(control_msg(status_msg.header.stamp, (control.steer, control.throttle)))


def bench_ros(steps: int, traffic: int, track: str = DEFAULT_TRACK, warmup: int = 20) -> dict:
    """Lockstep steps/s through the sim node against the same loop in-process."""
    world, driver = make_world(traffic, track)
    inproc_a = inprocess_loop(world, steps // 2, driver)
    sim = NodeProcess('sim', python_module_command(
        'curla_sim.ros.sim_node', {'traffic': traffic, 'track': track}))
    rclpy.init()
    node = Controller(ScriptedDriver(get_track(track), target_kmh=60.0))
    executor = make_executor()
    executor.add_node(node)
    try:
        reset_until_observed(executor, node.reset_client, lambda: node.steps > 0)
        if not spin_until(executor, lambda: node.steps >= warmup, 60.0):
            raise RuntimeError(f'lockstep stalled after {node.steps} steps during warm-up')
        start_steps, t0 = node.steps, time.perf_counter()
        spin_until(executor, lambda: node.steps >= start_steps + steps, 600.0)
        ros_rate = (node.steps - start_steps) / (time.perf_counter() - t0)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        sim.stop()
    inproc_b = inprocess_loop(world, steps - steps // 2, driver)
    world.close()
    inproc = 2.0 / (1.0 / inproc_a + 1.0 / inproc_b)
    return {
        'steps': steps, 'traffic': traffic, 'track': track,
        'ros_steps_per_s': round(ros_rate, 1), 'inprocess_steps_per_s': round(inproc, 1),
        'ratio': round(ros_rate / inproc, 3),
    }
