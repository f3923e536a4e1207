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
exit.

The node serves nothing: it is created without parameter services, so its parameters are
the ones it started with, and it spins the EventsExecutor (`run_node(serves=False)`),
whose wake-ups cost less of its own Python than SingleThreadedExecutor's. It is on the
lockstep path of every worker, so with two workers that Python was a large share of its
CPU (bench/README.md, "The trainer on the EventsExecutor"). It only calls services (the
sims' resets and parameters, the agent's save), which the EventsExecutor does.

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
waits for the new recorder: until every topic of the bag has a reader of the recorder's
that it did not have when the restart was listed (the dead recorder's readers linger in
the graph for ~20 s, so counting readers would not do), at most `recorder_wait_s`.

Workers (`workers` > 1): one episode loop per worker, each on that worker's topics, reset
service and sim (under /w<k>, `topics.worker_namespace`), with its own phase, status
sequence and watchdog, and one TrainerCore serving all of them in WorkerLoop's order
(`trainer_workers` has the rules: begin at the plan, evaluation on worker 0, idle workers
wait for another's episode end). A checkpoint saves the trainer state of the moment it was
due while the other workers go on. With a bag the recorder records every worker
(`workers` too): the first episode waits for its readers of every worker's topics
(`trainer_workers.recorder_readers`), and so does the episode after a restart.

Remote workers (`remote_workers`, started with `curla worker` on another host): the first
episode waits for them as for the local ones, saying so every 10 s ("waiting for remote
worker /w1"). One silent `stall_timeout_s` mid-run is lost (`trainer_workers`, the module
docstring): its episode ends aborted, the agent is told it is idle, the run goes on with
the others; it is asked every PROBE_EVERY_S while its nodes are in the graph whether it is
back, and rejoins with the next plan once its sim answers.
"""

import functools
import json
import time
from dataclasses import dataclass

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
    run_nodes,
    seconds_problem,
)
from curla_sim.ros.convert import reward_msg
from curla_sim.ros.drops import DropCounter, Rejected, status_values, warn_drop
from curla_sim.ros.params import declare_config
from curla_sim.ros.topics import parse_workers
from curla_sim.track import get_track
from curla_trainer.bag.policy import recorded_topic_names
from curla_trainer.episode import Termination
from curla_trainer.errors import ConfigError
from curla_trainer.launch import check_remote_workers, recorder_restarts
from curla_trainer.ros.trainer_workers import (
    ENCODER_NODE,
    RECORDER_NODE,
    Checkpoints,
    Notice,
    Phase,
    Slot,
    Watch,
    agent_parameters,
    idle_workers,
    missing_end,
    probe_due,
    recorder_readers,
    sim_parameters,
    waiting_line,
    watch,
    without_episode,
    worker_names,
)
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
    remote_workers: str = ''
    """The workers (comma-separated numbers, never 0) that run on other hosts (`curla
    worker`): one that goes silent is lost to the run until it is back, not waited for."""


def new_reader_on_each(before: dict[str, frozenset], now: dict[str, frozenset]) -> bool:
    """Every topic of `before` has a reader (a GID) now that it did not have then."""
    return all(now.get(topic, frozenset()) - gids for topic, gids in before.items())


class TrainerNode(Node):
    """Drives episodes; see the module docstring."""

    def __init__(self, **kwargs):
        super().__init__('curla_trainer', start_parameter_services=False, **kwargs)
        p = {**declare_config(self, TrainerParams), **declare_config(self, TrainerNodeParams)}
        self.p = p
        for name in ('stall_timeout_s', 'recorder_wait_s'):
            problem = seconds_problem(name, p[name])
            if problem:
                raise ConfigError(problem)
        config = trainer_config(p, switches_eval_action=True)  # sets the agent's eval_action
        length = get_track(p['track']).length
        run_dir = p['run_dir'] or None
        if p['resume']:
            self.core = TrainerCore.resume(config, length, run_dir)
        else:
            self.core = TrainerCore(config, length, run_dir,
                                    curriculum=evaluation_schedule(p, length))

        workers = self.core.workers
        try:
            self.remote = check_remote_workers(
                parse_workers(p['remote_workers'], 'remote_workers'), workers)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.slots = [Slot(worker_names(k, workers, p['sim_node'])) for k in range(workers)]
        self._waiting = Notice()
        self._pub_rewards = []
        self._resets = []
        self._sim_params = []
        for k, slot in enumerate(self.slots):
            self._pub_rewards.append(lean_publisher(self, JointState, slot.names.reward))
            lean_subscription(self, JointState, slot.names.status,
                              functools.partial(self._on_status, k))
            self._resets.append(self.create_client(Trigger, slot.names.reset))
            self._sim_params.append(AsyncParameterClient(self, slot.names.sim_node))
        # A lost worker is back when both its nodes answer (a new sim may come up before
        # the encoder, whose dead predecessor's endpoints still linger in the graph).
        self._probes = [[self._sim_params[k], AsyncParameterClient(
            self, f'{slot.names.namespace}/{ENCODER_NODE}')] for k, slot in enumerate(self.slots)]
        self._pub_episode = self.create_publisher(String, topics.EPISODE, LATCHED_QOS)
        self._save = self.create_client(Trigger, topics.AGENT_SAVE)
        self._agent_params = AsyncParameterClient(self, p['agent_node'])
        self._checkpoints = Checkpoints()
        self._idle_told = ''

        self._run_phase: Phase | None = None
        """FINISHING or FINISHED once the run ends; None while the workers run."""
        self._run_since = time.monotonic()
        self.drops = DropCounter()
        self._start_gate = SettleGate(self.p['settle_s'])
        self._lockstep_since: float | None = None
        self._recorder_waived = False
        self._recorder_restarts = 0
        self._recorder_restarts = self._count_recorder_restarts()
        self._old_readers: dict[str, frozenset] | None = None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.2, self._watchdog, clock=steady)

    @property
    def phase(self) -> Phase:
        """The run's phase once it ends (FINISHING, FINISHED), else worker 0's."""
        return self._run_phase or self.slots[0].phase

    @property
    def sequence(self):
        """Worker 0's StatusSequence (the only one with one worker)."""
        return self.slots[0].sequence

    def _who(self, k: int) -> str:
        """A log line's worker prefix: none with one worker."""
        return f'worker {k}: ' if self.core.workers > 1 else ''

    # --- episode loop ----------------------------------------------------------------
    def _start_next(self, k: int) -> None:
        """Worker k is between episodes: start its next one, then any idle worker's."""
        self._start(k)
        self._start_idle()

    def _start_idle(self) -> None:
        """Start the idle workers' plans, if they have one now; end a run where none has."""
        for k, slot in enumerate(self.slots):
            if slot.phase is Phase.IDLE:
                self._start(k)
        if without_episode(self.slots):
            if not self.core.finished:
                self.get_logger().warning('no worker has an episode and the curriculum is '
                                          'not finished; ending the run')
            self._finish()
        else:
            self._tell_idle()

    def _tell_idle(self) -> None:
        """Several workers: tell the agent which have no episode (held ones do not wait)."""
        idle = idle_workers(self.slots)
        if self.core.workers > 1 and idle != self._idle_told:
            self._idle_told = idle
            self._agent_params.set_parameters([Parameter('idle_workers', value=idle)])

    def _start(self, k: int) -> None:
        """Begin worker k's next plan now (WorkerLoop's order), then configure it.

        A lost worker gets none until it is back (`_rejoin`).
        """
        slot = self.slots[k]
        if slot.phase is Phase.LOST:
            return
        slot.sequence.end()
        plan = self.core.next_plan(k)
        if plan is None:
            slot.set_phase(Phase.IDLE)
            return
        self.core.begin(plan)  # before another worker asks: the curriculum numbers at begin
        slot.plan = plan
        if self._old_readers is not None:
            slot.set_phase(Phase.AWAITING_RECORDER)
            return
        self._configure(k)

    def _configure(self, k: int) -> None:
        """Send worker k's planned episode parameters to its sim and (worker 0) the agent."""
        slot = self.slots[k]
        slot.set_phase(Phase.CONFIGURING)
        requests = [(self._sim_params[k], sim_parameters(slot.plan))]
        agent = agent_parameters(slot.plan, self.core.workers,
                                 self.core.curriculum.config.round_episodes)
        if agent:
            requests.append((self._agent_params, agent))
        slot.pending = len(requests)
        for client, params in requests:
            client.set_parameters([Parameter(name, value=value) for name, value in params]
                                  ).add_done_callback(functools.partial(self._on_configured, k))

    def _on_configured(self, k: int, future) -> None:
        results = future.result()
        failed = [r.reason for r in (results.results if results else []) if not r.successful]
        if failed:
            self.get_logger().error(f'{self._who(k)}a node refused the episode configuration: '
                                    f'{failed}')
        slot = self.slots[k]
        slot.pending -= 1
        slot.hear()
        if slot.pending == 0 and slot.phase is Phase.CONFIGURING:
            self._request_reset(k)

    def _restart_episode(self, k: int) -> None:
        # No word to the recorder: it keeps a frame by the sim's status of the same stamp,
        # which carries the `evaluation` parameter set above (curla_trainer.bag.recording).
        self.core.begin(self.slots[k].plan)  # its steps forgotten: state 0 comes next
        self._request_reset(k)

    def _request_reset(self, k: int) -> None:
        slot = self.slots[k]
        slot.set_phase(Phase.RESETTING)
        slot.episode_id = None
        slot.sequence.await_reset()
        self._resets[k].call_async(Trigger.Request()).add_done_callback(
            functools.partial(self._on_reset, k))

    def _on_reset(self, k: int, future) -> None:
        response = future.result()
        if response is None or not response.success:
            why = response.message if response else 'no response'
            self.get_logger().error(f'{self._who(k)}sim reset failed: {why}; retrying')
            return  # the watchdog retries
        slot = self.slots[k]
        if slot.phase is Phase.LOST:
            return  # a reply from before it was lost: its episode is over
        reply = json.loads(response.message)
        slot.episode_id = int(reply['episode'])
        slot.steps, slot.wall = 0, time.monotonic()
        slot.last_status = time.monotonic()
        slot.hear(slot.last_status)
        early, others = slot.sequence.begin(slot.episode_id, reply['stamp_ns'],
                                            reply.get('period_ns'))
        for _ in range(others):
            self.drops.drop('status early unmatched')
        if early is not None:
            self._on_status(k, early)  # now admitted as the episode's step 0

    def _drop(self, reason: str, detail: str) -> None:
        warn_drop(self.get_logger(), self.drops, reason, detail)

    def _on_status(self, k: int, msg: JointState) -> None:
        try:
            values = status_values(msg)
        except Rejected as exc:
            self._drop(f'status {exc.reason}', f'{self._who(k)}{exc}')
            return
        slot = self.slots[k]
        episode, step = int(values['episode']), int(values['step'])
        stamp_ns = ns_from_stamp(msg.header.stamp)
        if slot.phase is Phase.RESETTING and slot.episode_id is None:
            # before the reset reply: keep a step 0 until the reply says which is the sim's
            problem = slot.sequence.hold(episode, step, stamp_ns, msg)
        else:
            problem = slot.sequence.admit(episode, step, stamp_ns)
            if problem is None:
                self._answer(k, values, msg)
                return
        if problem is not None:
            self._drop(f'status {problem}', f'{self._who(k)}episode {episode} step {step} '
                       f'stamp {stamp_ns} ns; expected episode {slot.sequence.episode} step '
                       f'{slot.sequence.next_step}')

    def _answer(self, k: int, values: dict[str, float], msg: JointState) -> None:
        """Reward and done for worker k's next status (its StatusSequence admitted it)."""
        slot = self.slots[k]
        episode, step = int(values['episode']), int(values['step'])
        if slot.phase is Phase.RESETTING:
            slot.set_phase(Phase.RUNNING)
        slot.last_status = time.monotonic()
        slot.hear(slot.last_status)
        decision = self.core.on_step(values, ns_from_stamp(msg.header.stamp), worker=k)
        slot.steps += 1
        self._pub_rewards[k].publish(reward_msg(msg.header.stamp, decision.reward,
                                                decision.done, decision.truncated, episode,
                                                step))
        if decision.done:
            self._end_episode(k, decision.record)

    def _end_episode(self, k: int, record) -> None:
        slot = self.slots[k]
        sim_episode, slot.episode_id = slot.episode_id, None
        slot.sequence.end()
        wall = max(time.monotonic() - slot.wall, 1e-9)
        self.get_logger().info(progress_line(record, self.core.curriculum, record.steps + 1,
                                             wall, self.core.workers))
        self._pub_episode.publish(String(data=self.core.summary(record, sim_episode)))
        if self.core.checkpoint_due and self.core.run_dir is not None:
            # The state of now: the other workers go on while the agent saves.
            token = self._checkpoints.due(self.core.state_text())
            if slot.phase is not Phase.LOST:
                slot.set_phase(Phase.CHECKPOINTING)
            self._save.call_async(Trigger.Request()).add_done_callback(
                functools.partial(self._on_saved, k, token))
        else:
            self._start_next(k)

    def _on_saved(self, k: int, token: int, future) -> None:
        response = future.result()
        success = response is not None and response.success
        text = self._checkpoints.replied(token, success)
        if text is not None:
            self.core.save_state(text)
        elif not success:
            self.get_logger().error('agent checkpoint failed; trainer state not advanced')
        if self.slots[k].phase is Phase.CHECKPOINTING:
            self._start_next(k)
        else:  # lost meanwhile (and maybe back, with its next episode begun)
            self._start_idle()

    def _finish(self) -> None:
        # The last reward and summary are still on their way to the recorder (another
        # process): end once every reliable reader has acknowledged them (_drain).
        self._run_phase = Phase.FINISHING
        self._run_since = time.monotonic()

    DRAIN_S = 2.0
    """At the end, wait at most this long for the readers to acknowledge the last messages."""

    def _drain(self) -> None:
        if time.monotonic() - self._run_since < self.DRAIN_S:
            now = Duration(seconds=0)
            if not (all(pub.wait_for_all_acked(now) for pub in self._pub_rewards)
                    and self._pub_episode.wait_for_all_acked(now)):
                return
        self.core.close()
        self._run_phase = Phase.FINISHED
        self.get_logger().info('run finished')

    def _recorder_ready(self) -> bool:
        """The recorder's subscriptions are in the graph, every worker's (`recorder_readers`).

        This node's own topics count their matched readers, the others the graph's.
        """
        own = {pub.topic_name: pub for pub in (self._pub_episode, *self._pub_rewards)}
        return all((own[topic].get_subscription_count() if topic in own
                    else self.count_subscribers(topic)) >= readers
                   for topic, readers in recorder_readers(s.names for s in self.slots)
                   ) and all(self._readers().values())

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

    def _count_recorder_restarts(self) -> int:
        if not (self.p['bag_dir'] and self.core.run_dir):
            return 0
        try:
            return recorder_restarts(self.core.run_dir)
        except (OSError, ValueError) as exc:  # a file this node cannot read: no waiting
            self.get_logger().warning(f'cannot read the restarts file of the run: {exc}')
            return self._recorder_restarts

    def _readers(self) -> dict[str, frozenset]:
        """The GIDs of the recorder's readers on every topic of the bag.

        The graph learns of each of the recorder's subscriptions on its own, and under load
        they come seconds apart: a recorder seen on some topics may not yet read the others
        (a run's first controls were missing from its bag that way), so a recorder is ready
        only with a reader on each.
        """
        return {topic: frozenset(bytes(info.endpoint_gid) for info in
                                 self.get_subscriptions_info_by_topic(topic)
                                 if info.node_name == RECORDER_NODE)
                for topic in recorded_topic_names(workers=len(self.slots))}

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
        for k, slot in enumerate(self.slots):
            if slot.phase is Phase.AWAITING_RECORDER:
                self._configure(k)

    # --- watchdog --------------------------------------------------------------------
    def _lockstep_ready(self) -> bool:
        """Services up, and every worker's lockstep topics have both ends."""
        return self._agent_params.services_are_ready() and all(
            self._worker_ready(k) for k in range(len(self.slots)))

    def _worker_ready(self, k: int) -> bool:
        """Worker k's sim services are up and its lockstep topics have both ends."""
        return (self._resets[k].service_is_ready()
                and self._sim_params[k].services_are_ready()
                and self._pub_rewards[k].get_subscription_count() >= 1
                and missing_end(self.slots[k].names, self._endpoint_nodes) is None)

    def _endpoint_nodes(self, topic: str, kind: str) -> list[str]:
        """The node names of `topic`'s 'publishers' or 'subscribers' in the graph."""
        infos = (self.get_publishers_info_by_topic if kind == 'publishers'
                 else self.get_subscriptions_info_by_topic)(topic)
        return [info.node_name for info in infos]

    def _say_waiting(self, now: float) -> None:
        """Before the first episode: say which workers are not there yet (every 10 s).

        At once for a remote one (its host may not have started it yet); a local one only
        after 10 s, since they all take a few seconds to start.
        """
        missing = [k for k in range(len(self.slots)) if not self._worker_ready(k)]
        if not missing or (not set(missing) & self.remote
                           and now - self._run_since < self._waiting.every_s):
            return
        line = waiting_line(missing, self.remote, [s.names for s in self.slots])
        if self._waiting.due(line, now):
            self.get_logger().info(line)

    # --- remote workers ----------------------------------------------------------------
    def _lose(self, k: int) -> None:
        """Remote worker k went silent: end its episode (aborted) and go on without it."""
        slot = self.slots[k]
        record = self.core.abort(Termination.ABORTED, worker=k, empty=True)
        slot.set_phase(Phase.LOST)  # before the episode's end: its next plan is not its
        slot.sequence.end()
        slot.episode_id = None
        self.get_logger().warning(
            f'remote worker {k} ({slot.names.namespace}) silent for '
            f'{self.p["stall_timeout_s"]} s: lost' + (
                f', its episode {record.episode} ends aborted' if record else '')
            + '; the run goes on with the others (it rejoins once its sim answers again)')
        if record is not None:
            self._end_episode(k, record)
        else:
            self._start_idle()

    def _probe(self, k: int, now: float) -> None:
        """Ask lost worker k's nodes whether they are back (a dead one's never answer)."""
        self.slots[k].probed = now
        answered: set[int] = set()
        for i, client in enumerate(self._probes[k]):
            client.get_parameters(['use_sim_time']).add_done_callback(
                functools.partial(self._on_probed, k, i, answered))

    def _on_probed(self, k: int, node: int, answered: set, future) -> None:
        """One node of lost worker k answered a probe; all of that probe's have: it rejoins."""
        slot = self.slots[k]
        if future.result() is not None:
            answered.add(node)
        if slot.phase is not Phase.LOST or len(answered) < len(self._probes[k]):
            return
        self.get_logger().info(f'remote worker {k} ({slot.names.namespace}) is back after '
                               f'{time.monotonic() - slot.since:.1f} s: it rejoins')
        slot.set_phase(Phase.IDLE)
        self._start(k)
        self._tell_idle()

    def _watchdog(self) -> None:
        if self._run_phase is Phase.FINISHING:
            self._drain()
            return
        if self._run_phase is Phase.FINISHED:
            return
        now = time.monotonic()
        if self.p['bag_dir']:
            self._watch_recorder()
        if not self._start_gate.opened:
            # A step 0 published before the encoder or the agent listens would stall the
            # first episode.
            ready = self._lockstep_ready()
            ready = self._recording_ready(ready, now) and ready
            if not ready:
                self._say_waiting(now)
            if self._start_gate.update(ready, now):
                for k in range(len(self.slots)):
                    self.slots[k].hear(now)  # the wait for the others was not its silence
                    self._start(k)
                self._start_idle()
            return
        waiting = [s for s in self.slots if s.phase is Phase.AWAITING_RECORDER]
        if waiting:
            self._recorder_back(now - min(s.since for s in waiting))
        for k, slot in enumerate(self.slots):
            # Graph queries only for a lost worker (most ticks have none).
            if slot.phase is Phase.LOST and probe_due(slot, self._worker_ready(k), now):
                self._probe(k, now)
            action = watch(slot, now, self.p['stall_timeout_s'], remote=k in self.remote)
            if action is Watch.LOSE:
                self._lose(k)
            elif action is not None:
                self._act_on(k, action)
            if self._run_phase is not None:
                return

    def _act_on(self, k: int, action: Watch) -> None:
        """The watchdog's action for a quiet worker of the graph's own (not a lost one)."""
        if action is Watch.ABORT:
            self.get_logger().warning(
                f'{self._who(k)}lockstep stalled for {self.p["stall_timeout_s"]} s; '
                'aborting the episode')
        else:
            self.get_logger().warning(self._who(k) + action.value)
        if action is Watch.RESET_AGAIN:
            self._request_reset(k)
        elif action is Watch.RESTART:
            self._restart_episode(k)
        elif action is Watch.ABORT:
            record = self.core.abort(Termination.ABORTED, worker=k)
            if record is not None:
                self._end_episode(k, record)
            else:
                self._start_next(k)
        elif action is Watch.RECONFIGURE:
            self._start_next(k)

    def destroy_node(self):
        """Log what was dropped; close the metrics files with the node."""
        exit_logger(self).info(self.drops.summary())
        self.core.close()
        return super().destroy_node()


class UntilFinished:
    """`finished` for `run_nodes`: true once the trainer is FINISHED, and from then on.

    The trainer is the `index`-th node; `done` says afterwards whether it ever finished.
    """

    def __init__(self, index: int = 0):
        self.index, self.done = index, False

    def __call__(self, nodes) -> bool:
        """Whether the trainer among `nodes` has finished (at this check or before)."""
        self.done = self.done or nodes[self.index].phase is Phase.FINISHED
        return self.done


def main(args=None) -> None:
    """Run until the curriculum is finished (exit 0); stopped before that, exit 1."""
    import sys

    finished = UntilFinished()
    run_nodes([TrainerNode], args, finished=finished, serves=False)
    if not finished.done:
        sys.exit(1)


if __name__ == '__main__':
    main()

