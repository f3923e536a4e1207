"""Agent node: latent + status + reward of a step in, control of that step out (same stamp).

Thin: messages become numpy values, the pure OnlineAgent decides and learns, results go
back out as messages. `python -m curla_agent.ros.agent_node` starts it.

Input checks (counted per reason, logged at exit): a latent, status or reward that is
malformed, misses a field, holds NaN/inf or an impossible value is dropped before the
join, so it can neither complete a step nor replace the real part; a part for a stamp
already handled is dropped as stale or duplicate; a reward whose episode and step differ
from the status of its stamp is not used. A step whose reward never came is acted on
after `reward_timeout_s` only when it is the step that follows the last one acted on and
no other step completed meanwhile (otherwise it is not the loop's step).
"""

import functools
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import Image, JointState
from std_srvs.srv import Trigger

from curla_agent.errors import CurlaAgentError
from curla_agent.online import (
    EVAL_ACTIONS,
    PPO_PARAMS,
    AgentMode,
    OnlineAgent,
    OnlineConfig,
    agent_configs,
)
from curla_agent.ppo.config import PPOConfig
from curla_agent.ros.latent_msgs import ImageMessageError, agent_latent
from curla_agent.tensorboard import ScalarLog
from curla_sim.configtools import coerce_fields, parse_enum
from curla_sim.ros import topics
from curla_sim.ros.common import (
    exit_logger,
    lean_publisher,
    lean_subscription,
    named_values,
    ns_from_stamp,
    run_node,
    seconds_problem,
    stamp_from_ns,
)
from curla_sim.ros.convert import control_msg
from curla_sim.ros.drops import DropCounter, Rejected, reward_values, status_values, warn_drop
from curla_sim.ros.join import StampJoin
from curla_sim.ros.params import config_from_node, declare_config
from curla_sim.ros.topics import parse_workers
from curla_sim.types import measurement_names

CHECKPOINT_NAME = 'agent.pt'
JOIN_CAPACITY = 64
"""Pending stamps the join keeps (a flood of foreign stamps evicts the newest first)."""
FIXED_PARAMS = PPO_PARAMS + ('speed_scale', 'normalize_obs', 'range_sensor', 'policy_file',
                             'load_on_start', 'workers')
"""Parameters that only act when the agent is built."""


@dataclass(frozen=True)
class AgentNodeParams:
    """The agent node's own parameters; the learning ones are PPOConfig's `PPO_PARAMS`."""

    mode: AgentMode = AgentMode.TRAIN
    """train (sample actions and learn) or eval (act, never learn)."""
    eval_action: str = ''
    """How evaluation acts: '' = the policy's eval_expected_action, else expected or mean
    (the trainer sets it with `mode` for each evaluation pass)."""
    checkpoint_dir: str = ''
    """Where the save and load services write and read agent.pt; '' = nowhere."""
    load_on_start: bool = False
    """Load checkpoint_dir/agent.pt at start (a resumed run)."""
    policy_file: str = ''
    """A trained policy to act with (its own file says what networks it needs); '' = learn."""
    tensorboard_dir: str = ''
    """Where the update metrics go as TensorBoard scalars; '' = nowhere."""
    reward_timeout_s: float = 2.0
    """How long a step waits for its reward before it is acted on without it."""
    speed_scale: float = OnlineConfig.measurement_scale[2]
    """Multiplier of the speed measurement (m/s) in the policy input: 1 / v_max."""
    normalize_obs: bool = OnlineConfig.normalize_obs
    """Normalise observations by running statistics (OnlineConfig.normalize_obs)."""
    range_sensor: bool = False
    """Also feed the policy the status's range sensor (gap_m and closing_mps: the car ahead
    in the lane), 5 measurements for 3. A policy file says for itself."""
    workers: int = 1
    """Rollout workers to act for: 1 = today's topics; N > 1 = the loops under /w0 ... /wN-1,
    one PPO stream each. `mode` and `eval_action` then switch worker 0 (the one that
    evaluates); the others train."""
    hold_timeout_s: float = 5.0
    """With several workers: how long a worker held for the update waits for a silent one
    before the update runs without it (a dead or lost worker). Below the trainer's
    `stall_timeout_s` (10 s; `curla train` refuses it otherwise): a held worker's loop is
    silent too, and the trainer would end its episode as stalled first."""
    idle_workers: str = ''
    """With several workers: the workers that have no episode now, comma-separated (the
    trainer sets it: its budget is promised to the episodes in flight). Held workers do
    not wait for them: once every worker the update waits for is idle it runs at once,
    as the in-process loop's release, not after hold_timeout_s. A lost remote worker is
    idle too; one that leaves the list has its step join reset (a rejoining worker's new
    sim starts its clock at 0 again)."""
    eval_round: int = -1
    """With several workers: the evaluation round worker 0's EVAL belongs to (the trainer
    sets it with `mode`); a new value takes a new snapshot of the policy, as a round
    evaluates the policy of its start, also straight after another round."""
    stage: int = 1
    """The curriculum stage of worker 0's episode (the trainer sets it with `mode`): from 2
    on, with `anchor_coef` > 0, the policy is anchored to the one stage 1 ended with
    (`OnlineAgent.set_stage`)."""

    def __post_init__(self):
        coerce_fields(self)


class _WorkerIO:
    """One worker's side of the node: its join of step parts and its control publisher."""

    def __init__(self, node: 'AgentNode', namespace: str, timeout_s: float):
        self.namespace = namespace
        self.join = StampJoin(('latent', 'status', 'reward'), capacity=JOIN_CAPACITY,
                              timeout_s=timeout_s, partial_ok=('latent', 'status'))
        self.expect_step: int | None = None
        """The step after the last one acted on."""
        self.held_stamp = None
        """The stamp of the step the agent holds for the update (its control comes later)."""
        self.control_pub = lean_publisher(node, JointState,
                                          topics.scoped(topics.CONTROL, namespace))


class AgentNode(Node):
    """Joins each step's inputs on header.stamp and answers with a control."""

    def __init__(self, **kwargs):
        super().__init__('curla_agent', **kwargs)
        p = config_from_node(self, AgentNodeParams)
        learning = declare_config(self, PPOConfig, names=PPO_PARAMS)
        if p.workers < 1:
            raise CurlaAgentError(f'workers must be >= 1, got {p.workers}')
        if p.policy_file:
            self.agent = OnlineAgent.from_file(p.policy_file, p.mode,
                                               warn=self.get_logger().warning,
                                               workers=p.workers)
        else:
            ppo, online = agent_configs({**learning, 'speed_scale': p.speed_scale,
                                         'normalize_obs': p.normalize_obs,
                                         'range_sensor': p.range_sensor})
            self.agent = OnlineAgent(ppo, online, p.mode, warn=self.get_logger().warning,
                                     workers=p.workers)
        ppo = self.agent.ppo
        self._measurements = measurement_names(ppo.n_measurements)
        for name in ('reward_timeout_s', 'hold_timeout_s'):
            problem = seconds_problem(name, getattr(p, name))
            if problem:
                raise CurlaAgentError(problem)
        self.drops = DropCounter()
        self._writer = None
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.workers = [_WorkerIO(self, topics.worker_namespace(k, p.workers),
                                  p.reward_timeout_s) for k in range(p.workers)]
        self.metrics_pub = self.create_publisher(JointState, topics.AGENT_METRICS, 10)
        for k, io in enumerate(self.workers):
            for msg_type, name, handler in ((Image, topics.LATENT, self._on_latent),
                                            (JointState, topics.STATUS, self._on_status),
                                            (JointState, topics.REWARD, self._on_reward)):
                lean_subscription(self, msg_type, topics.scoped(name, io.namespace),
                                  functools.partial(handler, k))
        self._idle = parse_workers(p.idle_workers)
        self._rest: Future | None = None
        """The save waiting for worker 0's last transition to get its reward (`_on_save`;
        its callback group runs one save at a time)."""
        # Its own group: a save awaiting the last step must not block the node's other
        # callbacks (the default group lets one run at a time, an awaiting one included).
        self.create_service(Trigger, topics.AGENT_SAVE, self._on_save,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_service(Trigger, topics.AGENT_LOAD, self._on_load)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        # Steady clock: with use_sim_time a stalled loop also stalls sim time.
        self.create_timer(0.1, self._on_expire_timer, clock=self._steady)
        if p.load_on_start:
            self.get_logger().info(self._load()[1])
        self.get_logger().info(
            f'agent ready: mode={self.agent.mode.value} obs_dim={ppo.obs_dim} '
            f'horizon={ppo.horizon} lr={ppo.lr} workers={p.workers}'
        )

    @property
    def join(self) -> StampJoin:
        """Worker 0's join (the only one with one worker)."""
        return self.workers[0].join

    def _param(self, name):
        return self.get_parameter(name).value

    # -- inputs ---------------------------------------------------------------------------

    def _on_latent(self, worker: int, msg: Image) -> None:
        try:
            latent = agent_latent(msg, self.agent.ppo.z_dim)
        except ImageMessageError as exc:
            self._drop(f'latent {exc.reason}', str(exc))
            return
        self._put(worker, msg.header.stamp, 'latent', latent)

    def _on_status(self, worker: int, msg: JointState) -> None:
        try:
            values = status_values(msg)
        except Rejected as exc:
            self._drop(f'status {exc.reason}', str(exc))
            return
        meas = np.array([values[n] for n in self._measurements], np.float32)
        self._put(worker, msg.header.stamp, 'status', (values['step'], meas, values['episode']))

    def _on_reward(self, worker: int, msg: JointState) -> None:
        try:
            v = reward_values(msg)
        except Rejected as exc:
            self._drop(f'reward {exc.reason}', str(exc))
            return
        self._put(worker, msg.header.stamp, 'reward',
                  (v['reward'], v['done'], v['truncated'], v['episode'], v['step']))

    def _drop(self, reason: str, detail: str) -> None:
        warn_drop(self.get_logger(), self.drops, reason, detail)

    def _put(self, worker: int, stamp, part, value) -> None:
        join = self.workers[worker].join
        stamp_ns = ns_from_stamp(stamp)
        parts = join.put(stamp_ns, part, value, now=time.monotonic())
        if join.last_drop is not None:
            self._drop(f'{part} {join.last_drop}', f'stamp {stamp_ns} ns')
        if parts is not None:
            self._step(worker, stamp, parts)

    def _on_expire_timer(self) -> None:
        for k, io in enumerate(self.workers):
            def follows_last(parts, io=io) -> bool:
                """A step without its reward is usable only if it follows the last one."""
                step = int(parts['status'][0])
                if step != io.expect_step:
                    self._drop('step without reward', f'step {step} is not the one after the '
                               f'last step acted on (expected {io.expect_step})')
                    return False
                return True

            for stamp_ns, parts in io.join.expire(now=time.monotonic(), accept=follows_last):
                self.get_logger().warning(f'no reward for stamp {stamp_ns} ns within '
                                          f'{io.join.timeout_s} s; acting without it')
                self._step(k, stamp_from_ns(stamp_ns), parts)
        if len(self.workers) > 1:
            self._publish(self.agent.release_stalled(self._param('hold_timeout_s')))
            self._release_for_idle()

    def _release_for_idle(self) -> None:
        """Update now when the held workers wait only for idle ones (`idle_workers`)."""
        waiting = self.agent.waiting_for()
        if self.agent.holds and waiting and set(waiting) <= self._idle:
            self._publish(self.agent.release_stalled(0.0))

    # -- the step -------------------------------------------------------------------------

    def _step(self, worker: int, stamp, parts) -> None:
        io = self.workers[worker]
        step, meas, episode = parts['status']
        reward, done, truncated = None, 0.0, 0.0
        if 'reward' in parts:
            reward, done, truncated, r_episode, r_step = parts['reward']
            if (r_episode, r_step) != (episode, step):
                self._drop('reward mismatch', f'reward for episode {r_episode:.0f} step '
                           f'{r_step:.0f} at the stamp of episode {episode:.0f} step {step:.0f}')
                reward, done, truncated = None, 0.0, 0.0
        done = float(done) >= 0.5
        io.expect_step = None if done else int(step) + 1
        outcome = self.agent.on_step(parts['latent'], meas, reward, done,
                                     int(step), truncated=float(truncated) >= 0.5,
                                     worker=worker)
        if outcome.action is not None:
            io.control_pub.publish(control_msg(stamp, outcome.action))
        elif not done:
            io.held_stamp = stamp  # held for the update: its control comes with `released`
        self._publish(outcome, stamp)
        if self._rest is not None and self.agent.workers[0].pending is None:
            self._rest.set_result(True)
            self._rest = None

    def _publish(self, outcome, stamp=None) -> None:
        """Send the controls an update released, and report its metrics."""
        for k, action in outcome.released:
            io = self.workers[k]
            if io.held_stamp is not None:
                io.control_pub.publish(control_msg(io.held_stamp, action))
                io.held_stamp = None
        if outcome.metrics is not None:
            self._report(stamp or self.get_clock().now().to_msg(), outcome.metrics)

    def _report(self, stamp, metrics: dict[str, float]) -> None:
        record = {k: float(metrics.get(k, math.nan)) for k in topics.AGENT_METRICS_FIELDS}
        self.metrics_pub.publish(named_values(stamp, record))
        self.get_logger().info('update ' + ' '.join(
            f'{k}={v:.4g}' for k, v in record.items()))
        tb_dir = self._param('tensorboard_dir')
        if tb_dir:
            if self._writer is None:
                self._writer = ScalarLog(tb_dir)
            self._writer.log_scalars(record, int(record['n_updates']), prefix='ppo/')
            self._writer.flush()

    # -- services and parameters ----------------------------------------------------------

    def _checkpoint_path(self) -> Path | None:
        directory = self._param('checkpoint_dir')
        return Path(directory) / CHECKPOINT_NAME if directory else None

    async def _on_save(self, request, response):
        path = self._checkpoint_path()
        if path is None:
            response.success, response.message = False, 'set the checkpoint_dir parameter'
            return response
        if len(self.workers) == 1 and self.agent.workers[0].pending is not None:
            # The trainer asks at an episode's end, and that episode's last step (its
            # latent, status and done reward) may reach this node after the request: wait
            # for it, at most reward_timeout_s, so that the checkpoint can keep the rollout
            # (OnlineAgent.save) and a resume trains on as the run would have. The
            # executor serves everything else meanwhile. Several workers' checkpoints
            # never keep rollouts: no wait.
            await self._at_rest(self._param('reward_timeout_s'))
        self.agent.save(path)
        response.success, response.message = True, f'saved {path}'
        return response

    async def _at_rest(self, timeout_s: float) -> None:
        """Until worker 0's pending transition has its reward, or `timeout_s` passed."""
        future = self._rest = Future()

        def give_up():
            if not future.done():
                self._rest = None
                future.set_result(False)

        timer = self.create_timer(timeout_s, give_up, clock=self._steady)
        try:
            if not await future:
                self.get_logger().warning(
                    f'save: the last step did not come within {timeout_s} s; saving without '
                    'the unfinished rollout')
        finally:
            self.destroy_timer(timer)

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
        eval_action = self.get_parameter('eval_action').value
        new_snapshot = False
        idle = None
        for param in params:
            if param.name == 'idle_workers':
                try:
                    idle = parse_workers(param.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif param.name == 'stage':  # an integer (rclpy checks the type)
                if self.agent.set_stage(param.value):
                    self.get_logger().info(
                        f'stage {param.value}: anchored to the policy stage 1 ended with '
                        f'(anchor_coef {self.agent.ppo.anchor_coef:g})')
            elif param.name == 'eval_round':  # an integer (rclpy checks the type)
                new_snapshot = param.value != self.get_parameter('eval_round').value
                mode = mode or self.agent.mode
            elif param.name == 'mode':
                try:
                    mode = parse_enum(AgentMode, param.value)
                except CurlaAgentError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif param.name == 'eval_action':
                if param.value not in ('', *EVAL_ACTIONS):
                    valid = ', '.join(repr(a) for a in ('', *EVAL_ACTIONS))
                    return SetParametersResult(successful=False, reason=(
                        f'eval_action must be one of {valid}, got {param.value!r}'))
                eval_action = param.value
                mode = mode or self.agent.mode
            elif param.name in FIXED_PARAMS:
                return SetParametersResult(
                    successful=False,
                    reason=f'{param.name} is fixed once the agent is built; restart the node '
                           'to change it (mode, checkpoint_dir, tensorboard_dir, reward_timeout_s '
                           'and hold_timeout_s can change at runtime)')
            elif param.name in ('reward_timeout_s', 'hold_timeout_s'):
                problem = seconds_problem(param.name, param.value)
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
        if idle is not None:
            for k in self._idle - idle:
                if k < len(self.workers):
                    # Back from idle: a remote worker that rejoins runs a new sim whose
                    # clock starts again at 0; stamps before its first are not stale.
                    self.workers[k].join.reset()
                    self.workers[k].expect_step = None
            self._idle = idle
        for param in params:
            if param.name == 'reward_timeout_s':
                for io in self.workers:
                    io.join.timeout_s = float(param.value)
        if mode is not None:
            self._publish(self.agent.set_mode(mode, eval_action=eval_action,
                                              new_snapshot=new_snapshot))
            self.get_logger().info(f'mode -> {mode.value}'
                                   + (f' ({self.agent.eval_action})'
                                      if mode is AgentMode.EVAL else ''))
        return SetParametersResult(successful=True)

    def destroy_node(self):
        """Log what was dropped; close the TensorBoard writer with the node."""
        summary = self.drops.summary()
        discarded = sum(io.join.n_discarded for io in self.workers)
        if discarded:
            summary += f'; {discarded} incomplete stamps discarded by the join'
        exit_logger(self).info(summary)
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
