"""Core values -> messages: the one builder of each record the graph publishes.

Status, collision, control, reward and camera images are built here (latents by
curla_agent.ros.latent_msgs); the nodes read them back through the checks of
curla_sim.ros.drops. No logic beyond packing.
"""

import math

import numpy as np
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image, JointState

from curla_sim.ros import topics
from curla_sim.ros.common import named_values
from curla_sim.types import Control, StepResult
from curla_sim.world import CameraConfig

FRAME_MAP = 'map'
FRAME_BASE = 'base_link'
FRAME_CAMERA = 'camera'


def image_msg(stamp, array: np.ndarray, frame_id: str = FRAME_CAMERA) -> Image:
    """An rgb8 (H, W, 3) or mono8 (H, W) uint8 array as sensor_msgs/Image (raw bytes)."""
    msg = Image()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(array.shape[0]), int(array.shape[1])
    channels = 1 if array.ndim == 2 else int(array.shape[2])
    msg.encoding = 'mono8' if channels == 1 else 'rgb8'
    msg.step = msg.width * channels
    msg.data = np.ascontiguousarray(array, dtype=np.uint8).tobytes()
    return msg


def camera_info_msg(cam: CameraConfig) -> CameraInfo:
    """Pinhole intrinsics of the dashboard camera (stamp filled per step)."""
    msg = CameraInfo()
    msg.header.frame_id = FRAME_CAMERA
    msg.width, msg.height = cam.width, cam.height
    fx = cam.width / 2.0 / math.tan(math.radians(cam.fov_deg) / 2.0)
    cx, cy = cam.width / 2.0, cam.height / 2.0
    msg.distortion_model = 'plumb_bob'
    msg.d = [0.0] * 5
    msg.k = [fx, 0.0, cx, 0.0, fx, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [fx, 0.0, cx, 0.0, 0.0, fx, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg


def odom_msg(stamp, res: StepResult) -> Odometry:
    """Ego pose in `map` and body-frame velocity (planar: yaw only)."""
    st = res.status
    msg = Odometry()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_MAP
    msg.child_frame_id = FRAME_BASE
    msg.pose.pose.position.x = st.x
    msg.pose.pose.position.y = st.y
    msg.pose.pose.orientation.z = math.sin(st.yaw / 2.0)
    msg.pose.pose.orientation.w = math.cos(st.yaw / 2.0)
    msg.twist.twist.linear.x = st.speed_mps
    return msg


def status_msg(stamp, res: StepResult, episode: int, is_eval: bool) -> JointState:
    """The status record (topics.STATUS_FIELDS) of one step."""
    values = res.status_values(episode, is_eval)
    return named_values(stamp, {name: values[name] for name in topics.STATUS_FIELDS})


def collision_msg(stamp, res: StepResult) -> JointState:
    """The collision record (topics.COLLISION_FIELDS): impulse N s in `map`, intensity, id."""
    ix, iy, iz = (float(v) for v in res.collision_impulse)
    values = (ix, iy, iz, res.status.collision_intensity, res.status.collision_other)
    return named_values(stamp, dict(zip(topics.COLLISION_FIELDS, values, strict=True)), FRAME_MAP)


def control_msg(stamp, action) -> JointState:
    """The control record of an action (steer, pedal): topics.CONTROL_FIELDS and the brake.

    `Control.from_action` maps the pedal: a negative one brakes.
    """
    return named_values(stamp, Control.from_action(action)._asdict())


def reward_msg(stamp, reward: float, done: bool, truncated: bool, episode: int,
               step: int) -> JointState:
    """The reward record (topics.REWARD_FIELDS) of one step; flags as 0.0 / 1.0."""
    return named_values(stamp, {'reward': reward, 'done': float(done),
                                'truncated': float(truncated), 'episode': float(episode),
                                'step': float(step)})


def clock_msg(stamp) -> Clock:
    """/clock at the step's sim time."""
    return Clock(clock=stamp)
