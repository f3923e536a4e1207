"""The trainer node: runs the curriculum over the graph.

Per episode: set the sim's episode parameters (seed, traffic, start point, evaluation) and the
agent's mode, ask the sim to reset, then answer every status with that state's reward
and done (TrainerCore does the math). On the last state it writes the record, publishes
the summary, checkpoints when due and starts the next episode. A steady-clock watchdog
re-asks for a reset whose first observation got lost and aborts an episode whose lockstep
loop stalled, so one dropped message never hangs a run.

Only the sim's statuses count: a status is used when it is well formed (every field,
finite, possible values) and is exactly the next one of the current episode: the sim's
episode id and step 0's stamp come with the reset reply (a service answer), step k must
be stamped t0 + k * period. Everything else is dropped, counted per reason and logged at
exit. The run's parameters are fixed once it has started (set-parameter requests are
refused with the reason), except `stall_timeout_s`.

The run's bag is written by the recorder node, a process of its own (rosbag2's design), so
this node's executor serves only its own few messages a step; it is on the lockstep path
(the agent waits for its reward). With a bag, the first episode waits for the recorder's
subscriptions too (at most `recorder_wait_s`), and at the end the node exits only once
every reliable reader of its reward and summary topics (the recorder among them) has
acknowledged the last reward and summary, at most DRAIN_S later; the launcher then stops
the recorder, which takes what is still queued and finalizes the bag.

A recorder that died is started again by the launcher, which lists the restart in the
run's restarts.json before it starts the new process. The node reads that file on its
watchdog tick; the episode under way goes on (the bag misses its end), and the next one
waits for the new recorder: until each recorded topic has a reader it did not have when
the restart was listed (the dead recorder's readers linger in the graph for ~20 s, so
counting readers would not do), at most `recorder_wait_s`.
"""

import json
import time
from dataclasses import dataclass
from enum import Enum

from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from curla_sim.ros import topics
from curla_sim.ros.common import (
    LATCHED_QOS,
    exit_logger,
    lean_publisher,
    lean_subscription,
    ns_from_stamp,
    run_node,
    seconds_problem,
)
from curla_sim.ros.convert import reward_msg
from curla_sim.ros.drops import DropCounter, Rejected, StatusSequence, status_values, warn_drop
from curla_sim.ros.params import declare_config
from curla_sim.track import get_track
from curla_trainer.episode import Termination
from curla_trainer.errors import ConfigError
from curla_trainer.launch import recorder_restarts
from curla_trainer.trainer import (
    SettleGate,
    TrainerCore,
    TrainerParams,
    evaluation_schedule,
    progress_line,
    trainer_config,
)


@dataclass(frozen=True)
class TrainerNodeParams:
    """The trainer node's own parameters; the run's are TrainerParams."""

    run_dir: str = ''
    """The run's directory (metrics, checkpoints, state); filled in by `curla train`."""
    bag_dir: str = ''
    """The run's bag, which the recorder node writes ('' = none): the trainer waits for it."""
    resume: bool = False
    """Continue the run in run_dir with its counters and stage."""
    stall_timeout_s: float = 10.0
    """A running episode whose lockstep loop is silent this long is aborted."""
    sim_node: str = 'curla_sim'
    """Name of the sim node (its episode parameters are set before each reset)."""
    agent_node: str = 'curla_agent'
    """Name of the agent node (its mode is set before each episode)."""
    settle_s: float = 1.0
    """Wait this long for the graph to settle before the first episode."""
    recorder_wait_s: float = 30.0
    """With a bag: wait at most this long for the recorder before the first episode, and
    for a restarted recorder before the episode after its restart."""


RUNTIME_PARAMS = ('stall_timeout_s',)
"""Trainer parameters a set-parameters request may change; the others shape the run."""


class Phase(Enum):
    """Where the trainer is in its episode loop."""

    CONFIGURING = 'configuring'
    RESETTING = 'resetting'
    RUNNING = 'running'
    CHECKPOINTING = 'checkpointing'
    AWAITING_RECORDER = 'awaiting recorder'
    FINISHING = 'finishing'
    FINISHED = 'finished'


def new_reader_on_each(before: dict[str, frozenset], now: dict[str, frozenset]) -> bool:
    """Every topic of `before` has a reader (a GID) now that it did not have then."""
    return all(now.get(topic, frozenset()) - gids for topic, gids in before.items())


class TrainerNode(Node):
    """Drives episodes; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('curla_trainer', **kwargs)
        p = {**declare_config(self, TrainerParams), **declare_config(self, TrainerNodeParams)}
        self.p = p
        for name in ('stall_timeout_s', 'recorder_wait_s'):
            problem = seconds_problem(name, p[name])
            if problem:
                raise ConfigError(problem)
        config = trainer_config(p, switches_eval_action=True)  # sets the agent's eval_action
        if config.workers != 1:
            raise ConfigError(f'workers {config.workers}: the trainer node runs one worker '
                              'for now; several run in-process (curla train --in-process)')
        length = get_track(p['track']).length
        run_dir = p['run_dir'] or None
        if p['resume']:
            self.core = TrainerCore.resume(config, length, run_dir)
        else:
            self.core = TrainerCore(config, length, run_dir,
                                    curriculum=evaluation_schedule(p, length))

        self._pub_reward = lean_publisher(self, JointState, topics.REWARD)
        self._pub_episode = self.create_publisher(String, topics.EPISODE, LATCHED_QOS)
        lean_subscription(self, JointState, topics.STATUS, self._on_status)
        self._reset = self.create_client(Trigger, topics.SIM_RESET)
        self._save = self.create_client(Trigger, topics.AGENT_SAVE)
        self._sim_params = AsyncParameterClient(self, p['sim_node'])
        self._agent_params = AsyncParameterClient(self, p['agent_node'])

        self.phase = Phase.CONFIGURING
        self._phase_since = time.monotonic()
        self._last_status = time.monotonic()
        self._episode_id: int | None = None
        self.drops = DropCounter()
        self.sequence = StatusSequence()
        self._pending = 0
        self._steps = 0
        self._ep_wall = time.monotonic()
        self._start_gate = SettleGate(self.p['settle_s'])
        self._lockstep_since: float | None = None
        self._recorder_waived = False
        self._plan = None
        self._recorder_restarts = 0
        self._recorder_restarts = self._count_recorder_restarts()
        self._old_readers: dict[str, frozenset] | None = None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._watchdog, clock=steady)
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _on_set_parameters(self, params) -> SetParametersResult:
        for param in params:
            if param.name in RUNTIME_PARAMS:
                problem = seconds_problem(param.name, param.value)
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
            elif param.name in self.p:
                return SetParametersResult(successful=False, reason=(
                    f'{param.name} is fixed once the run has started (the trainer read it at '
                    f'start); only {", ".join(RUNTIME_PARAMS)} can change at runtime'))
        for param in params:
            if param.name in RUNTIME_PARAMS:
                self.p[param.name] = float(param.value)
        return SetParametersResult(successful=True)

    # --- episode loop ----------------------------------------------------------------
    def _set_phase(self, phase: Phase) -> None:
        self.phase = phase
        self._phase_since = time.monotonic()

    def _start_next(self) -> None:
        self.sequence.end()
        plan = self.core.next_plan()
        if plan is None:
            self._finish()
            return
        self._plan = plan
        if self._old_readers is not None:
            self._set_phase(Phase.AWAITING_RECORDER)
            return
        self._configure()

    def _configure(self) -> None:
        """Send the planned episode's parameters to the sim and the agent."""
        plan = self._plan
        self._set_phase(Phase.CONFIGURING)
        sim = [Parameter('seed', value=int(plan.seed)), Parameter('traffic', value=plan.traffic),
               Parameter('start_s', value=float(plan.start_s)),
               Parameter('evaluation', value=bool(plan.evaluation))]
        mode = [Parameter('mode', value='eval' if plan.evaluation else 'train'),
                Parameter('eval_action', value=plan.eval_action or '')]
        self._pending = 2
        for client, params in ((self._sim_params, sim), (self._agent_params, mode)):
            client.set_parameters(params).add_done_callback(self._on_configured)

    def _on_configured(self, future) -> None:
        results = future.result()
        failed = [r.reason for r in (results.results if results else []) if not r.successful]
        if failed:
            self.get_logger().error(f'a node refused the episode configuration: {failed}')
        self._pending -= 1
        if self._pending == 0 and self.phase is Phase.CONFIGURING:
            self._begin_episode()

    def _begin_episode(self) -> None:
        # No word to the recorder: it keeps a frame by the sim's status of the same stamp,
        # which carries the `evaluation` parameter set above (curla_trainer.bag.recording).
        self.core.begin(self._plan)
        self._request_reset()

    def _request_reset(self) -> None:
        self._set_phase(Phase.RESETTING)
        self._episode_id = None
        self.sequence.await_reset()
        self._reset.call_async(Trigger.Request()).add_done_callback(self._on_reset)

    def _on_reset(self, future) -> None:
        response = future.result()
        if response is None or not response.success:
            why = response.message if response else 'no response'
            self.get_logger().error(f'sim reset failed: {why}; retrying')
            return  # the watchdog retries
        reply = json.loads(response.message)
        self._episode_id = int(reply['episode'])
        self._steps, self._ep_wall = 0, time.monotonic()
        self._last_status = time.monotonic()
        early, others = self.sequence.begin(self._episode_id, reply['stamp_ns'],
                                            reply.get('period_ns'))
        for _ in range(others):
            self.drops.drop('status early unmatched')
        if early is not None:
            self._on_status(early)  # now admitted as the episode's step 0

    def _drop(self, reason: str, detail: str) -> None:
        warn_drop(self.get_logger(), self.drops, reason, detail)

    def _on_status(self, msg: JointState) -> None:
        try:
            values = status_values(msg)
        except Rejected as exc:
            self._drop(f'status {exc.reason}', str(exc))
            return
        episode, step = int(values['episode']), int(values['step'])
        stamp_ns = ns_from_stamp(msg.header.stamp)
        if self.phase is Phase.RESETTING and self._episode_id is None:
            # before the reset reply: keep a step 0 until the reply says which is the sim's
            problem = self.sequence.hold(episode, step, stamp_ns, msg)
        else:
            problem = self.sequence.admit(episode, step, stamp_ns)
            if problem is None:
                self._answer(values, msg)
                return
        if problem is not None:
            self._drop(f'status {problem}', f'episode {episode} step {step} stamp {stamp_ns} '
                       f'ns; expected episode {self.sequence.episode} step '
                       f'{self.sequence.next_step}')

    def _answer(self, values: dict[str, float], msg: JointState) -> None:
        """Reward and done for the sim's next status (StatusSequence admitted it)."""
        episode, step = int(values['episode']), int(values['step'])
        if self.phase is Phase.RESETTING:
            self._set_phase(Phase.RUNNING)
        self._last_status = time.monotonic()
        decision = self.core.on_step(values, ns_from_stamp(msg.header.stamp))
        self._steps += 1
        self._pub_reward.publish(reward_msg(msg.header.stamp, decision.reward, decision.done,
                                            decision.truncated, episode, step))
        if decision.done:
            self._end_episode(decision.record)

    def _end_episode(self, record) -> None:
        sim_episode, self._episode_id = self._episode_id, None
        self.sequence.end()
        wall = max(time.monotonic() - self._ep_wall, 1e-9)
        self.get_logger().info(progress_line(record, self.core.curriculum, record.steps + 1, wall))
        self._pub_episode.publish(String(data=self.core.summary(record, sim_episode)))
        if self.core.checkpoint_due and self.core.run_dir is not None:
            self._set_phase(Phase.CHECKPOINTING)
            self._save.call_async(Trigger.Request()).add_done_callback(self._on_saved)
        else:
            self._start_next()

    def _on_saved(self, future) -> None:
        response = future.result()
        if response is not None and response.success:
            self.core.save_state()
        else:
            self.get_logger().error('agent checkpoint failed; trainer state not advanced')
        self._start_next()

    def _finish(self) -> None:
        # The last reward and summary are still on their way to the recorder (another
        # process): end once every reliable reader has acknowledged them (_drain).
        self._set_phase(Phase.FINISHING)

    DRAIN_S = 2.0
    """At the end, wait at most this long for the readers to acknowledge the last messages."""

    def _drain(self) -> None:
        if time.monotonic() - self._phase_since < self.DRAIN_S:
            now = Duration(seconds=0)
            if not (self._pub_reward.wait_for_all_acked(now)
                    and self._pub_episode.wait_for_all_acked(now)):
                return
        self.core.close()
        self._set_phase(Phase.FINISHED)
        self.get_logger().info('run finished')

    def _recorder_ready(self) -> bool:
        """The recorder's subscriptions are in the graph (it is the only reader of /odom)."""
        return (self._pub_episode.get_subscription_count() >= 1
                and self._pub_reward.get_subscription_count() >= 2
                and self.count_subscribers(topics.ODOM) >= 1
                and self.count_subscribers(topics.IMAGE) >= 2)

    def _recording_ready(self, lockstep: bool, now: float) -> bool:
        """No bag, the recorder is there, or it was waited for `recorder_wait_s` in vain."""
        if not self.p['bag_dir'] or self._recorder_waived:
            return True
        if self._recorder_ready():
            return True
        self._lockstep_since = (self._lockstep_since or now) if lockstep else None
        if self._lockstep_since is not None and (
                now - self._lockstep_since > self.p['recorder_wait_s']):
            self._recorder_waived = True
            self.get_logger().warning(
                f'no recorder for {self.p["bag_dir"]} after {self.p["recorder_wait_s"]} s; '
                'starting without it (the bag misses what is published before it joins)')
            return True
        return False

    # --- a restarted recorder -------------------------------------------------------
    RECORDED = (topics.REWARD, topics.EPISODE, topics.ODOM, topics.IMAGE)
    """Topics whose readers tell a new recorder (it is the only reader of /odom)."""

    def _count_recorder_restarts(self) -> int:
        if not (self.p['bag_dir'] and self.core.run_dir):
            return 0
        try:
            return recorder_restarts(self.core.run_dir)
        except (OSError, ValueError) as exc:  # a file this node cannot read: no waiting
            self.get_logger().warning(f'cannot read the restarts file of the run: {exc}')
            return self._recorder_restarts

    def _readers(self) -> dict[str, frozenset]:
        return {topic: frozenset(bytes(info.endpoint_gid) for info in
                                 self.get_subscriptions_info_by_topic(topic))
                for topic in self.RECORDED}

    def _watch_recorder(self) -> None:
        """Note a recorder restart listed since the last tick: the next episode waits."""
        count = self._count_recorder_restarts()
        if count > self._recorder_restarts:
            self._recorder_restarts = count
            self._old_readers = self._readers()
            self.get_logger().info('the recorder was restarted: the next episode waits for it')

    def _recorder_back(self, waited: float) -> None:
        if new_reader_on_each(self._old_readers, self._readers()):
            self.get_logger().info(f'the new recorder joined after {waited:.1f} s')
        elif waited > self.p['recorder_wait_s']:
            self.get_logger().warning(
                f'no new recorder after {self.p["recorder_wait_s"]} s; going on (the bag '
                'misses what is published before it joins)')
        else:
            return
        self._old_readers = None
        self._configure()

    # --- watchdog --------------------------------------------------------------------
    def _watchdog(self) -> None:
        if self.phase is Phase.FINISHING:
            self._drain()
            return
        now = time.monotonic()
        if self.p['bag_dir']:
            self._watch_recorder()
        if not self._start_gate.opened:
            # Services up, and every lockstep topic has both ends: a step 0 published
            # before the encoder or the agent listens would stall the first episode.
            ready = (self._reset.service_is_ready() and self._sim_params.services_are_ready()
                     and self._agent_params.services_are_ready()
                     and self._pub_reward.get_subscription_count() >= 1
                     and self.count_subscribers(topics.IMAGE) >= 1
                     and self.count_publishers(topics.LATENT) >= 1
                     and self.count_subscribers(topics.LATENT) >= 1
                     and self.count_subscribers(topics.STATUS) >= 2
                     and self.count_subscribers(topics.CONTROL) >= 1
                     and self.count_publishers(topics.CONTROL) >= 1)
            ready = self._recording_ready(ready, now) and ready
            if self._start_gate.update(ready, now):
                self._start_next()
            return
        waited = now - self._phase_since
        if self.phase is Phase.AWAITING_RECORDER:
            self._recorder_back(waited)
        elif self.phase is Phase.RESETTING and waited > 3.0:
            self.get_logger().warning('no first observation 3 s after reset; resetting again')
            self._request_reset()
        elif self.phase is Phase.RUNNING and self._steps == 1 and now - self._last_status > 2.0:
            # Only step 0 came: a node missed it while its subscription was still matching.
            # Nothing was learned from this episode yet, so starting it again is harmless.
            self.get_logger().warning('no answer to step 0 within 2 s; restarting the episode')
            self._begin_episode()
        elif self.phase is Phase.RUNNING and now - self._last_status > self.p['stall_timeout_s']:
            self.get_logger().warning(
                f'lockstep stalled for {self.p["stall_timeout_s"]} s; aborting the episode')
            record = self.core.abort(Termination.ABORTED)
            if record is not None:
                self._end_episode(record)
            else:
                self._start_next()
        elif self.phase is Phase.CONFIGURING and waited > 10.0:
            self.get_logger().warning('episode configuration unanswered for 10 s; retrying')
            self._start_next()

    def destroy_node(self):
        """Log what was dropped; close the metrics files with the node."""
        exit_logger(self).info(self.drops.summary())
        self.core.close()
        return super().destroy_node()


def main(args=None) -> None:
    """Run until the curriculum is finished (exit 0); stopped before that, exit 1."""
    import sys

    done = []

    def finished(node) -> bool:
        if node.phase is Phase.FINISHED:
            done.append(True)
        return bool(done)

    run_node(TrainerNode, args, finished=finished)
    if not done:
        sys.exit(1)


if __name__ == '__main__':
    main()

