"""Agent node: latent + status + reward of a step in, control of that step out (same stamp).

Thin: messages become numpy values, the pure OnlineAgent decides and learns, results go
back out as messages. `python -m curla_agent.ros.agent_node` starts it.
"""

import math
import time
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger

from curla_agent.errors import CurlaAgentError
from curla_agent.online import (
    PPO_PARAMS,
    AgentMode,
    OnlineAgent,
    agent_configs,
    agent_params_defaults,
)
from curla_sim.ros import topics
from curla_sim.ros.common import (
    lean_publisher,
    lean_subscription,
    named_values,
    ns_from_stamp,
    run_node,
    stamp_from_ns,
)
from curla_sim.ros.join import StampJoin

MEASUREMENTS = ('steer', 'throttle', 'speed_mps')
CHECKPOINT_NAME = 'agent.pt'


class AgentNode(Node):
    """Joins each step's inputs on header.stamp and answers with a control."""

    def __init__(self, **kwargs):
        super().__init__('curla_agent', **kwargs)
        self.declare_parameter('mode', AgentMode.TRAIN.value)
        self.declare_parameter('checkpoint_dir', '')
        self.declare_parameter('load_on_start', False)
        self.declare_parameter('policy_file', '')
        self.declare_parameter('tensorboard_dir', '')
        self.declare_parameter('reward_timeout_s', 2.0)
        learning = agent_params_defaults()
        for name, default in learning.items():
            self.declare_parameter(name, default)

        p = self._param
        mode = AgentMode.from_name(p('mode'))
        if p('policy_file'):
            # A trained policy to act with: its own file says what networks it needs.
            self.agent = OnlineAgent.from_file(p('policy_file'), mode,
                                               warn=self.get_logger().warning)
        else:
            ppo, online = agent_configs({n: p(n) for n in learning})
            self.agent = OnlineAgent(ppo, online, mode, warn=self.get_logger().warning)
        ppo = self.agent.ppo
        self.join = StampJoin(('latent', 'status', 'reward'), timeout_s=p('reward_timeout_s'),
                              partial_ok=('latent', 'status'))
        self._writer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)

        self.control_pub = lean_publisher(self, JointState, topics.CONTROL)
        self.metrics_pub = self.create_publisher(JointState, topics.AGENT_METRICS, 10)
        lean_subscription(self, Image, topics.LATENT, self._on_latent)
        lean_subscription(self, JointState, topics.STATUS, self._on_status)
        lean_subscription(self, JointState, topics.REWARD, self._on_reward)
        self.create_service(Trigger, topics.AGENT_SAVE, self._on_save)
        self.create_service(Trigger, topics.AGENT_LOAD, self._on_load)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Steady clock: with use_sim_time a stalled loop also stalls sim time.
        self.create_timer(0.1, self._on_expire_timer, clock=self._steady)
        if p('load_on_start'):
            self.get_logger().info(self._load()[1])
        self.get_logger().info(
            f'agent ready: mode={self.agent.mode.value} obs_dim={ppo.obs_dim} '
            f'horizon={ppo.horizon} lr={ppo.lr}'
        )

    def _param(self, name):
        return self.get_parameter(name).value

    # -- inputs ---------------------------------------------------------------------------

    def _on_latent(self, msg: Image) -> None:
        if msg.encoding != '32FC1' or len(msg.data) != 4 * msg.width * msg.height:
            self.get_logger().warning(
                f'latent: encoding {msg.encoding!r} with {len(msg.data)} bytes for '
                f'{msg.width}x{msg.height}; expected 32FC1 with 4 bytes per value'
            )
            latent = np.full(self.agent.ppo.z_dim, np.nan, np.float32)
        else:
            latent = np.frombuffer(bytes(msg.data), np.float32)
        self._put(msg.header.stamp, 'latent', latent)

    def _on_status(self, msg: JointState) -> None:
        values = dict(zip(msg.name, msg.position, strict=False))
        step = values.get('step', math.nan)
        meas = np.array([values.get(n, math.nan) for n in MEASUREMENTS], np.float32)
        self._put(msg.header.stamp, 'status', (step, meas))

    def _on_reward(self, msg: JointState) -> None:
        values = dict(zip(msg.name, msg.position, strict=False))
        self._put(msg.header.stamp, 'reward', (values.get('reward'), values.get('done', 0.0),
                                               values.get('truncated', 0.0)))

    def _put(self, stamp, part, value) -> None:
        parts = self.join.put(ns_from_stamp(stamp), part, value, now=time.monotonic())
        if parts is not None:
            self._step(stamp, parts)

    def _on_expire_timer(self) -> None:
        for stamp_ns, parts in self.join.expire(now=time.monotonic()):
            self.get_logger().warning(f'no reward for stamp {stamp_ns} ns within '
                                      f'{self.join.timeout_s} s; acting without it')
            self._step(stamp_from_ns(stamp_ns), parts)

    # -- the step -------------------------------------------------------------------------

    def _step(self, stamp, parts) -> None:
        step, meas = parts['status']
        reward, done, truncated = parts.get('reward', (None, 0.0, 0.0))
        if not math.isfinite(step):
            self.get_logger().warning('status lacks a finite step; dropping this step')
            return
        action = self.agent.on_step(parts['latent'], meas, reward, float(done) >= 0.5,
                                    int(step), truncated=float(truncated) >= 0.5)
        if action is not None:
            self.control_pub.publish(named_values(
                stamp, dict(zip(topics.CONTROL_FIELDS, action.tolist(), strict=True))))
        if self.agent.last.metrics is not None:
            self._report(stamp, self.agent.last.metrics)

    def _report(self, stamp, metrics: dict[str, float]) -> None:
        record = {k: float(metrics.get(k, math.nan)) for k in topics.AGENT_METRICS_FIELDS}
        self.metrics_pub.publish(named_values(stamp, record))
        self.get_logger().info('update ' + ' '.join(
            f'{k}={v:.4g}' for k, v in record.items()))
        tb_dir = self._param('tensorboard_dir')
        if tb_dir:
            if self._writer is None:
                from torch.utils.tensorboard import SummaryWriter

                self._writer = SummaryWriter(tb_dir)
            step = int(record['n_updates'])
            for key, value in record.items():
                self._writer.add_scalar(f'ppo/{key}', value, step)
            self._writer.flush()

    # -- services and parameters ----------------------------------------------------------

    def _checkpoint_path(self) -> Path | None:
        directory = self._param('checkpoint_dir')
        return Path(directory) / CHECKPOINT_NAME if directory else None

    def _on_save(self, request, response):
        path = self._checkpoint_path()
        if path is None:
            response.success, response.message = False, 'set the checkpoint_dir parameter'
        else:
            self.agent.save(path)
            response.success, response.message = True, f'saved {path}'
        return response

    def _on_load(self, request, response):
        response.success, response.message = self._load()
        return response

    def _load(self) -> tuple[bool, str]:
        path = self._checkpoint_path()
        if path is None:
            return False, 'set the checkpoint_dir parameter'
        try:
            self.agent.load(path)
        except CurlaAgentError as exc:
            return False, str(exc)
        return True, f'loaded {path} (update {self.agent.learner.n_updates})'

    def _on_set_parameters(self, params) -> SetParametersResult:
        mode = None
        for param in params:
            if param.name == 'mode':
                try:
                    mode = AgentMode.from_name(param.value)
                except CurlaAgentError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif param.name in PPO_PARAMS + ('speed_scale', 'policy_file'):
                return SetParametersResult(
                    successful=False,
                    reason=f'{param.name} is fixed once the agent is built; restart the node '
                           'to change it (mode, checkpoint_dir, tensorboard_dir and '
                           'reward_timeout_s can change at runtime)')
            elif param.name == 'reward_timeout_s':
                self.join.timeout_s = float(param.value)
        if mode is not None:
            self.agent.set_mode(mode)
            self.get_logger().info(f'mode -> {mode.value}')
        return SetParametersResult(successful=True)

    def destroy_node(self):
        """Close the TensorBoard writer with the node."""
        if self._writer is not None:
            self._writer.close()
        return super().destroy_node()


def main(args=None) -> None:
    """Entry point: one AgentNode on the lockstep executor, 1 torch thread."""
    import torch

    torch.set_num_threads(1)
    run_node(AgentNode, args=args)


if __name__ == '__main__':
    main()
