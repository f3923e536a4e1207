"""The trainer node's bookkeeping per rollout worker, without rclpy (unit-tested alone).

The node runs one episode loop per worker (configure, reset, answer statuses, checkpoint)
against that worker's sim on its own topics, and one TrainerCore for all of them. This
module holds what is pure in that: the names a worker's loop uses, the parameters an
episode sets, a worker's place in its loop (`Slot`), what the watchdog does about a
silent one (`watch`), and the order of checkpoints that overlap (`Checkpoints`).

The rules are WorkerLoop's (curla_trainer.inprocess), read for messages: a worker between
episodes asks the core for its next plan and begins it at once (the curriculum numbers
episodes at begin, so the next worker's plan depends on it), then configures its sim and,
on worker 0, the agent's mode, then resets. A worker the core has no plan for waits
(`Phase.IDLE`) until another worker's episode ends, and the agent is told (`idle_workers`)
so that the workers it holds for the update do not wait for an idle one (WorkerLoop's
release of held workers). Evaluation runs on worker 0 only.
"""

import time
from dataclasses import dataclass, field
from enum import Enum

from curla_sim.ros import topics
from curla_sim.ros.drops import StatusSequence


class Phase(Enum):
    """Where a worker (or, FINISHING and FINISHED, the whole run) is in its episode loop."""

    CONFIGURING = 'configuring'
    RESETTING = 'resetting'
    RUNNING = 'running'
    CHECKPOINTING = 'checkpointing'
    AWAITING_RECORDER = 'awaiting recorder'
    IDLE = 'idle'
    """No plan for this worker now (the budget is promised to the episodes in flight, or a
    round is owed to worker 0): it waits for another worker's episode to end."""
    FINISHING = 'finishing'
    FINISHED = 'finished'


@dataclass(frozen=True)
class WorkerNames:
    """The topics, service and sim node one worker's loop uses."""

    namespace: str
    """'' with one worker (today's names), else '/w<k>' (`topics.worker_namespace`)."""
    status: str
    reward: str
    reset: str
    image: str
    latent: str
    control: str
    odom: str
    sim_node: str
    """The sim node's fully qualified name when namespaced ('/w1/curla_sim'), else its name."""


def worker_names(worker: int, workers: int, sim_node: str = 'curla_sim') -> WorkerNames:
    """Worker `worker`'s names in a run of `workers` (the launcher starts its sim there)."""
    ns = topics.worker_namespace(worker, workers)
    sim = sim_node if not ns or sim_node.startswith('/') else f'{ns}/{sim_node}'
    return WorkerNames(ns, *(topics.scoped(name, ns) for name in (
        topics.STATUS, topics.REWARD, topics.SIM_RESET, topics.IMAGE, topics.LATENT,
        topics.CONTROL, topics.ODOM)), sim)


def recorder_readers(workers) -> list[tuple[str, int]]:
    """(topic, readers it has with the recorder there) of the topics that tell a recorder.

    `workers` are the WorkerNames of the run's workers. The recorder reads every worker's
    topics (`curla_trainer.bag.policy.recorded_topic_names`): it is the only reader of a
    worker's odom and of the episode summaries, and one more of its reward (besides the
    agent) and its image (besides the encoder). A recorder that follows one worker only
    is not ready.
    """
    return [(topics.EPISODE, 1)] + [(topic, readers) for names in workers for topic, readers
                                    in ((names.reward, 2), (names.odom, 1), (names.image, 2))]


RECORDER_NODE = 'curla_recorder'
"""The recorder node's name (curla_trainer.ros.recorder_node)."""


def recorder_on_every_topic(readers: dict[str, list[str]], recorder: str = RECORDER_NODE) -> bool:
    """Every topic of `readers` (topic -> the node names of its readers) has the recorder.

    The graph learns of each of the recorder's subscriptions on its own, and under load
    they come seconds apart: a recorder seen on some topics may not yet read the others
    (a run's first controls were missing from its bag that way).
    """
    return all(recorder in names for names in readers.values())


def sim_parameters(plan) -> list[tuple[str, object]]:
    """The sim parameters of a planned episode (set before its reset)."""
    return [('seed', int(plan.seed)), ('traffic', plan.traffic),
            ('start_s', float(plan.start_s)), ('evaluation', bool(plan.evaluation))]


def agent_parameters(plan, workers: int, round_episodes: int) -> list[tuple[str, object]]:
    """The agent parameters of a planned episode; [] when it sets none.

    The agent node's `mode` and `eval_action` address worker 0, the one that evaluates;
    the others always train, so their episodes set nothing. With several workers worker 0
    also says its evaluation round (`eval_round`): a new one makes the agent take a new
    snapshot of the policy (a round evaluates the policy of its start, as WorkerLoop's
    `new_snapshot`), also when worker 0 goes from one round straight into the next.
    """
    if plan.worker != 0:
        return []
    params = [('mode', 'eval' if plan.evaluation else 'train'),
              ('eval_action', plan.eval_action or '')]
    if workers > 1 and plan.evaluation:
        params.append(('eval_round', int(plan.eval_index) // max(int(round_episodes), 1)))
    return params


@dataclass
class Slot:
    """One worker's place in its episode loop."""

    names: WorkerNames
    phase: Phase = Phase.CONFIGURING
    since: float = field(default_factory=time.monotonic)
    """When it entered `phase` (monotonic s)."""
    last_status: float = field(default_factory=time.monotonic)
    """When its last status was answered (or its reset replied)."""
    plan: object = None
    """The episode it runs (begun in the core), None before the first."""
    episode_id: int | None = None
    """The sim's id of the episode under way (from the reset reply), None until then."""
    sequence: StatusSequence = field(default_factory=StatusSequence)
    pending: int = 0
    """Configuration replies still to come."""
    steps: int = 0
    """States answered in the episode."""
    wall: float = field(default_factory=time.monotonic)
    """When the episode's reset replied (its steps/s)."""

    def set_phase(self, phase: Phase, now: float | None = None) -> None:
        """Enter `phase` (now, or at monotonic `now`)."""
        self.phase = phase
        self.since = time.monotonic() if now is None else now


def idle_workers(slots) -> str:
    """The agent's `idle_workers` value: the idle slots' workers, comma-separated."""
    return ','.join(str(k) for k, slot in enumerate(slots) if slot.phase is Phase.IDLE)


class Watch(Enum):
    """What the watchdog does about a worker whose loop went quiet."""

    RESET_AGAIN = 'no first observation 3 s after reset; resetting again'
    RESTART = 'no answer to step 0 within 2 s; restarting the episode'
    ABORT = 'lockstep stalled; aborting the episode'
    RECONFIGURE = 'episode configuration unanswered for 10 s; retrying'


RESET_WAIT_S = 3.0
STEP0_WAIT_S = 2.0
CONFIGURE_WAIT_S = 10.0


def watch(slot: Slot, now: float, stall_timeout_s: float) -> Watch | None:
    """The watchdog's action for `slot` at monotonic `now`, or None (all is well).

    A reset whose first observation got lost is asked again; an episode with only step 0
    answered (a node missed it while its subscription was still matching; nothing learned
    from it yet) is started again; a running episode silent `stall_timeout_s` is aborted;
    an unanswered configuration is sent again.
    """
    waited = now - slot.since
    quiet = now - slot.last_status
    if slot.phase is Phase.RESETTING and waited > RESET_WAIT_S:
        return Watch.RESET_AGAIN
    if slot.phase is Phase.RUNNING and slot.steps == 1 and quiet > STEP0_WAIT_S:
        return Watch.RESTART
    if slot.phase is Phase.RUNNING and quiet > stall_timeout_s:
        return Watch.ABORT
    if slot.phase is Phase.CONFIGURING and waited > CONFIGURE_WAIT_S:
        return Watch.RECONFIGURE
    return None


class Checkpoints:
    """Agent saves in flight, each with the trainer state of the moment it was due.

    With several workers one worker's checkpoint is saved while the others go on, and two
    may overlap; a reply writes its state only if no later one was written (the saved
    trainer state never goes back).
    """

    def __init__(self):
        self._next = 0
        self._texts: dict[int, str] = {}
        self._written = -1

    def due(self, state_text: str) -> int:
        """A checkpoint is due with this trainer state: its token (pass it to `replied`)."""
        token = self._next
        self._next += 1
        self._texts[token] = state_text
        return token

    def replied(self, token: int, success: bool) -> str | None:
        """The agent answered save `token`: the state text to write now, or None."""
        text = self._texts.pop(token)
        if not success or token < self._written:
            return None
        self._written = token
        return text

    @property
    def in_flight(self) -> int:
        """Saves not answered yet."""
        return len(self._texts)
