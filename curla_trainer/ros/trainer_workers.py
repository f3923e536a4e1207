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

Remote workers (`remote_workers`: started on another host with `curla worker`, not by the
launcher, which restarts the graph only for a node of its own that died): one whose loop
is silent `stall_timeout_s` is lost (`Phase.LOST`, `Watch.LOSE`); its episode ends as
aborted (also one that had no state yet, so no number stays begun), the agent is told as
of an idle one, and the run goes on with the others. While it is lost the trainer asks it
now and then whether it is back (`probe_due`: a parameter request to its sim, which a
dead node's endpoints lingering in the graph never answer); once it answers, it rejoins
with the next plan. A remote worker's silence is not a reason to restart the graph, and
worker 0, which evaluates, is never remote.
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
    LOST = 'lost'
    """A remote worker that went silent: no episode, not waited for, asked now and then
    whether it is back (`probe_due`)."""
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


def lockstep_ends(names: WorkerNames) -> list[tuple[str, str, int]]:
    """(topic, 'publishers' or 'subscribers', how many) one worker's lockstep needs.

    The ends of the chain, the recorder not counted: the encoder reads the image and
    writes the latent, the agent reads the latent and the reward and writes the control,
    the sim reads the control, the trainer and the agent read the status.
    """
    return [(names.image, 'subscribers', 1), (names.latent, 'publishers', 1),
            (names.latent, 'subscribers', 1), (names.status, 'subscribers', 2),
            (names.control, 'subscribers', 1), (names.control, 'publishers', 1),
            (names.reward, 'subscribers', 1)]


def missing_end(names: WorkerNames, endpoints) -> str | None:
    """The first end of worker `names`' lockstep not in the graph yet, or None.

    `endpoints(topic, kind)` gives the node names of the topic's publishers or subscribers
    (`kind` as in `lockstep_ends`). The recorder's do not count: with a bag it reads the
    image, the latent, the control and the reward too, so counting it let a run start
    before the encoder or the agent listened, and step 0 went unanswered.
    """
    for topic, kind, wanted in lockstep_ends(names):
        if sum(node != RECORDER_NODE for node in endpoints(topic, kind)) < wanted:
            return f'{kind} of {topic}'
    return None
ENCODER_NODE = 'curla_encoder'
"""A worker's encoder node's name (its sim's is the trainer's `sim_node`)."""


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
    `new_snapshot`), also when worker 0 goes from one round straight into the next. The
    curriculum `stage` lets the agent anchor its policy at the switch (`anchor_coef`).
    """
    if plan.worker != 0:
        return []
    params = [('mode', 'eval' if plan.evaluation else 'train'),
              ('eval_action', plan.eval_action or ''), ('stage', int(plan.stage))]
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
    heard: float = field(default_factory=time.monotonic)
    """When the worker last answered anything (a configuration, a reset, a status), or when
    the trainer began asking it after a pause (`ASKING`): its silence is measured from here."""
    probed: float | None = None
    """Lost: when it was last asked whether it is back (None: not since it was lost)."""

    def set_phase(self, phase: Phase, now: float | None = None) -> None:
        """Enter `phase` (now, or at monotonic `now`).

        Entering a phase that waits on the worker from one that does not starts its
        silence anew: time spent checkpointing or waiting for the recorder is not its own.
        """
        now = time.monotonic() if now is None else now
        if phase in ASKING and self.phase not in ASKING:
            self.heard = now
        if phase is Phase.LOST:
            self.probed = None
        self.phase, self.since = phase, now

    def hear(self, now: float | None = None) -> None:
        """The worker answered (at monotonic `now`)."""
        self.heard = time.monotonic() if now is None else now


ASKING = (Phase.CONFIGURING, Phase.RESETTING, Phase.RUNNING)
"""The phases that wait on the worker's nodes (a remote one silent in them is lost)."""


def idle_workers(slots) -> str:
    """The agent's `idle_workers` value: the idle and lost slots' workers, comma-separated.

    Neither has an episode, so a worker held for the update must not wait for them.
    """
    return ','.join(str(k) for k, slot in enumerate(slots)
                    if slot.phase in (Phase.IDLE, Phase.LOST))


def without_episode(slots) -> bool:
    """No worker has an episode, nor gets one by waiting (every one idle or lost): the end."""
    return all(slot.phase in (Phase.IDLE, Phase.LOST) for slot in slots)


class Watch(Enum):
    """What the watchdog does about a worker whose loop went quiet."""

    RESET_AGAIN = 'no first observation 3 s after reset; resetting again'
    RESTART = 'no answer to step 0 within 2 s; restarting the episode'
    ABORT = 'lockstep stalled; aborting the episode'
    RECONFIGURE = 'episode configuration unanswered for 10 s; retrying'
    LOSE = 'remote worker silent; going on without it until it is back'


RESET_WAIT_S = 3.0
STEP0_WAIT_S = 2.0
CONFIGURE_WAIT_S = 10.0


def watch(slot: Slot, now: float, stall_timeout_s: float,
          remote: bool = False) -> Watch | None:
    """The watchdog's action for `slot` at monotonic `now`, or None (all is well).

    A reset whose first observation got lost is asked again; an episode with only step 0
    answered (a node missed it while its subscription was still matching; nothing learned
    from it yet) is started again; a running episode silent `stall_timeout_s` is aborted;
    an unanswered configuration is sent again. A `remote` worker that answered nothing for
    `stall_timeout_s` in any phase that waits on it (resets and configurations asked again
    included) is lost instead: the launcher cannot restart it, so asking on would stall
    the run where the others can go on.
    """
    waited = now - slot.since
    quiet = now - slot.last_status
    if remote and slot.phase in ASKING and now - slot.heard > stall_timeout_s:
        return Watch.LOSE
    if slot.phase is Phase.RESETTING and waited > RESET_WAIT_S:
        return Watch.RESET_AGAIN
    if slot.phase is Phase.RUNNING and slot.steps == 1 and quiet > STEP0_WAIT_S:
        return Watch.RESTART
    if slot.phase is Phase.RUNNING and quiet > stall_timeout_s:
        return Watch.ABORT
    if slot.phase is Phase.CONFIGURING and waited > CONFIGURE_WAIT_S:
        return Watch.RECONFIGURE
    return None


PROBE_EVERY_S = 2.0
"""A lost worker is asked whether it is back at most this often."""


def probe_due(slot: Slot, present: bool, now: float) -> bool:
    """Whether to ask lost `slot` now if it is back.

    Yes when its nodes are `present` in the graph (they may be a dead process's, lingering
    until their lease ends: hence the question) and it was not asked in the last
    PROBE_EVERY_S.
    """
    return (slot.phase is Phase.LOST and present
            and (slot.probed is None or now - slot.probed >= PROBE_EVERY_S))


def waiting_line(missing, remote, names) -> str:
    """The start's progress line for the workers whose nodes are not in the graph yet.

    `missing` are worker numbers, `remote` the remote ones, `names` every worker's
    WorkerNames: 'waiting for remote worker /w1 (start it with the `curla worker` command
    `curla train` printed)'.
    """
    far = [names[k].namespace for k in missing if k in remote]
    near = [names[k].namespace or 'the sim and encoder' for k in missing if k not in remote]
    parts = []
    if far:
        parts.append(f'remote worker{"s" if len(far) > 1 else ""} {", ".join(far)} (start '
                     f'{"them" if len(far) > 1 else "it"} with the `curla worker` command '
                     '`curla train` printed)')
    if near:
        parts.append(f'local worker{"s" if len(near) > 1 else ""} {", ".join(near)}')
    return 'waiting for ' + ' and '.join(parts)


class Notice:
    """A progress line said when it changes, and again every `every_s` while it holds."""

    def __init__(self, every_s: float = 10.0):
        self.every_s = every_s
        self._said: tuple[str, float] | None = None

    def due(self, text: str, now: float) -> bool:
        """Say `text` now (monotonic `now`)? Remembers it when so."""
        if self._said is not None and self._said[0] == text and (
                now - self._said[1] < self.every_s):
            return False
        self._said = (text, now)
        return True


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
