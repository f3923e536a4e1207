"""The whole lockstep loop in one process, without ROS: worlds, encoder, agent, trainer.

The same cores as the graph, called in the graph's order (sim -> encoder -> trainer ->
agent -> sim), so it is the reference the graph is measured and checked against.

Workers (`WorkerLoop`): N worlds stepped round-robin in this one process, as SB3's
DummyVecEnv steps its envs on one core, with one encoder, one `OnlineAgent(workers=N)` and
one `TrainerCore` serving all of them. A worker the agent holds (its rollout stream is full
until every training worker's is) simply waits its turn; its action comes in a later step's
`released`. With one worker the loop makes the calls of `run_episode`, one for one.
"""

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np

from curla_sim.track import DEFAULT_TRACK
from curla_sim.types import Control, EpisodeConfig, StepResult
from curla_sim.world import World
from curla_trainer.episode import EpisodeRecord
from curla_trainer.errors import ConfigError
from curla_trainer.trainer import TrainerCore

Observe = Callable[[World, StepResult, np.ndarray], None]
"""observe(world, result, action): a state and the action taken in it (bench tools)."""


def run_episode(world: World, encoder, agent, core: TrainerCore,
                max_steps: int | None = None,
                observe: Observe | None = None) -> tuple[EpisodeRecord | None, int]:
    """Run the core's next episode to its end (or `max_steps` states); (record, states).

    One worker, one episode at a time (`curla eval`, and the reference `WorkerLoop` is
    checked against). An evaluation episode acts with its plan's `eval_action`
    ('' = the agent's own). `observe` sees every state acted on, with its action.
    """
    from curla_agent.online import AgentMode

    plan = core.next_plan()
    if plan is None:
        return None, 0
    core.begin(plan)
    agent.set_stage(plan.stage)
    if plan.evaluation:
        agent.set_mode(AgentMode.EVAL, eval_action=plan.eval_action or None)
    else:
        agent.set_mode(AgentMode.TRAIN)
    res = world.reset(EpisodeConfig(seed=plan.seed, traffic=plan.traffic,
                                    start_s=plan.start_s, evaluation=plan.evaluation))
    states = 0
    while True:
        latent = encoder(res.image)
        status = res.status_values(world.episode, plan.evaluation)
        decision = core.on_step(status, res.sim_time_ns)
        measurements = res.status.measurements(agent.ppo.n_measurements)
        action = agent.on_step(latent, measurements, decision.reward, decision.done, res.step,
                               truncated=decision.truncated).action
        states += 1
        if decision.done:
            return decision.record, states
        if observe is not None:
            observe(world, res, action)
        if max_steps is not None and states >= max_steps:
            return core.abort(), states
        res = world.step(Control.from_action(action))


OnRecord = Callable[[EpisodeRecord, int, float], None]
"""on_record(record, states, wall_s): a finished episode, its states and its wall time."""


class _Slot:
    """One worker's place in the round-robin: its world and its episode's progress."""

    def __init__(self, world: World):
        self.world = world
        self.plan = None
        self.action = None
        """The action to step the world with next; None while the agent holds the worker."""
        self.states = 0
        self.t0 = 0.0


class WorkerLoop:
    """N worlds stepped round-robin in one process, feeding one agent and one trainer core.

    Each turn a worker with an action steps its world and its new state goes through the
    encoder, the core and the agent (`worker=k`); a worker between episodes starts the plan
    the core has for it; a held worker waits. When every worker with an episode is held
    and the others have no plan (the budget is promised to the episodes in flight), the
    agent updates without the idle ones (`release_stalled`), so the held episodes run to
    their cut.
    """

    def __init__(self, worlds: Sequence[World], encoder, agent, core: TrainerCore):
        if len(worlds) != core.workers:
            raise ConfigError(f'{len(worlds)} worlds for a trainer of {core.workers} workers')
        agent_workers = len(getattr(agent, 'workers', ())) or 1
        if agent_workers != core.workers:
            raise ConfigError(f'the agent acts for {agent_workers} workers, the trainer runs '
                              f'{core.workers}')
        self.slots = [_Slot(world) for world in worlds]
        self.encoder, self.agent, self.core = encoder, agent, core
        self.states = 0
        """States processed over all workers."""

    def run(self, on_record: OnRecord | None = None,
            max_states: int | None = None) -> int:
        """Step until the run is finished, or `max_states` states; the states processed.

        `on_record` gets every finished episode right after the agent saw its last state
        (checkpoint there). With `max_states`, the episodes running when it is reached are
        aborted and handed over too.
        """
        on_record = on_record or (lambda record, states, wall: None)
        start = self.states
        while not self.core.finished:
            progressed = False
            for k, slot in enumerate(self.slots):
                if slot.plan is None:
                    progressed |= self._start(k, on_record)
                elif slot.action is not None:
                    self._advance(k, on_record)
                    progressed = True
                if max_states is not None and self.states - start >= max_states:
                    self._abort_all(on_record)
                    return self.states - start
            if not progressed and not self._release_held():
                break  # nothing runs and nothing is held: no plan for anyone
        return self.states - start

    def _start(self, k: int, on_record: OnRecord) -> bool:
        from curla_agent.online import AgentMode

        slot = self.slots[k]
        plan = self.core.next_plan(k)
        if plan is None:
            return False
        slot.t0 = time.perf_counter()
        self.core.begin(plan)
        self.agent.set_stage(plan.stage)
        if plan.evaluation:
            # A round evaluates the policy of its start: its first episode takes a new
            # snapshot (with several workers), the others keep it.
            first = plan.eval_index % self.core.curriculum.config.round_episodes == 0
            outcome = self.agent.set_mode(AgentMode.EVAL, eval_action=plan.eval_action or None,
                                          worker=k, new_snapshot=first)
        else:
            outcome = self.agent.set_mode(AgentMode.TRAIN, worker=k)
        self._release(outcome.released)
        slot.plan, slot.states = plan, 0
        res = slot.world.reset(EpisodeConfig(seed=plan.seed, traffic=plan.traffic,
                                             start_s=plan.start_s, evaluation=plan.evaluation))
        self._process(k, res, on_record)
        return True

    def _advance(self, k: int, on_record: OnRecord) -> None:
        slot = self.slots[k]
        action, slot.action = slot.action, None
        res = slot.world.step(Control.from_action(action))
        self._process(k, res, on_record)

    def _process(self, k: int, res, on_record: OnRecord) -> None:
        slot = self.slots[k]
        latent = self.encoder(res.image)
        status = res.status_values(slot.world.episode, slot.plan.evaluation)
        decision = self.core.on_step(status, res.sim_time_ns, worker=k)
        measurements = res.status.measurements(self.agent.ppo.n_measurements)
        outcome = self.agent.on_step(latent, measurements, decision.reward, decision.done,
                                     res.step, truncated=decision.truncated, worker=k)
        self.states += 1
        slot.states += 1
        self._release(outcome.released)
        if decision.done:
            slot.plan = slot.action = None
            on_record(decision.record, slot.states, time.perf_counter() - slot.t0)
        else:
            slot.action = outcome.action  # None: held until a later step's `released`

    def _release(self, released) -> None:
        for k, action in released:
            self.slots[k].action = action

    def _release_held(self) -> bool:
        """Update without the idle workers when only held ones are left; True if any went."""
        if not any(s.plan is not None and s.action is None for s in self.slots):
            return False
        outcome = self.agent.release_stalled(0.0)
        self._release(outcome.released)
        return bool(outcome.released)

    def _abort_all(self, on_record: OnRecord) -> None:
        for k, slot in enumerate(self.slots):
            if slot.plan is None:
                continue
            record = self.core.abort(worker=k)
            slot.plan = slot.action = None
            if record is not None:
                on_record(record, slot.states, time.perf_counter() - slot.t0)


def run_steps(worlds: World | Sequence[World], encoder, agent, core: TrainerCore, steps: int,
              on_record: Callable[[EpisodeRecord], None] | None = None) -> float:
    """Run episodes until `steps` states were processed (over all workers); states per second.

    `worlds`: one World, or one per worker of the core (and the agent).
    """
    if isinstance(worlds, World):
        worlds = [worlds]
    loop = WorkerLoop(worlds, encoder, agent, core)
    t0 = time.perf_counter()
    done = loop.run(None if on_record is None else lambda record, states, wall: on_record(record),
                    max_states=steps)
    return done / (time.perf_counter() - t0)


CHECKPOINT_NAME = 'agent.pt'
"""The agent checkpoint in runs/NAME/checkpoints/ (the agent node writes the same file)."""


class Loop(NamedTuple):
    """The cores of one run, wired as the graph wires them: a world per worker."""

    worlds: tuple[World, ...]
    encoder: object
    agent: object
    core: TrainerCore

    @property
    def world(self) -> World:
        """Worker 0's world (the only one with one worker)."""
        return self.worlds[0]

    def close(self) -> None:
        """Close the trainer's files and every world."""
        try:
            self.core.close()
        finally:
            for world in self.worlds:
                world.close()


def build_loop(params: dict, run_dir: Path | None = None, resume: bool = False,
               agent=None, curriculum=None) -> Loop:
    """The cores of a resolved params file (as `curla train` writes it), in one process.

    `agent` replaces the one the agent parameters describe (e.g. a loaded policy), and
    `curriculum` the trainer's schedule (e.g. an evaluation schedule). The trainer's
    `workers` parameter sets how many worlds there are (and the agent's workers).
    """
    import torch

    from curla_agent.online import AgentMode, OnlineAgent, agent_configs
    from curla_agent.vae.encoder import EncoderParams
    from curla_sim.configtools import section_config
    from curla_sim.world import SimConfig
    from curla_trainer.trainer import evaluation_schedule, trainer_config

    # One torch thread, as every node: the processes share the machine's cores.
    torch.set_num_threads(1)
    sim_p, enc_p, agent_p, trainer_p = (
        params.get(n, {}).get('ros__parameters', {})
        for n in ('curla_sim', 'curla_encoder', 'curla_agent', 'curla_trainer'))
    encoder = section_config(EncoderParams, enc_p).load()
    config = trainer_config(trainer_p, switches_eval_action=True)  # the loops do
    if agent is None:
        ppo, online = agent_configs(agent_p)  # it reads its own keys, the node's are ignored
        agent = OnlineAgent(ppo, online, AgentMode.TRAIN, workers=config.workers)
    sim = SimConfig.from_params({**sim_p, 'track': trainer_p.get('track', DEFAULT_TRACK)})
    worlds = []
    try:
        for _ in range(config.workers):
            worlds.append(World(sim))
        length = worlds[0].track.length
        if resume:
            core = TrainerCore.resume(config, length, run_dir)
        else:
            curriculum = curriculum or evaluation_schedule(trainer_p, length)
            core = TrainerCore(config, length, run_dir, curriculum=curriculum)
    except BaseException:
        for world in worlds:
            world.close()
        raise
    return Loop(tuple(worlds), encoder, agent, core)


BEST_NAME = 'best.json'


class BestEval:
    """The best evaluation episode so far (laps, then speed) and its checkpoint best.pt.

    As SB3's EvalCallback keeps `best_model`: a run's last checkpoint is not always its
    best policy, and shipping one needs the best.
    """

    def __init__(self, path: Path, laps: float = -1.0, speed: float = -1.0):
        self.path, self.laps, self.speed = path, laps, speed

    @classmethod
    def load(cls, path: Path) -> 'BestEval':
        """Read best.json if there is one."""
        import json

        if not path.exists():
            return cls(path)
        data = json.loads(path.read_text())
        return cls(path, float(data['laps']), float(data['avg_speed_kmh']))

    LAPS_RESOLUTION = 0.01
    """Laps closer than this (about 15 m of the training lap) count as as many: a 3-lap
    finish ends at the first state past the cap, so 3-lap episodes differ by up to a step's
    distance (3.0006 against 3.0000 laps), and the faster of them is the better."""

    def improves(self, record) -> bool:
        """More laps (by `LAPS_RESOLUTION` or more), or as many at a higher average speed."""
        if abs(record.laps - self.laps) < self.LAPS_RESOLUTION:
            return record.avg_speed_kmh > self.speed
        return record.laps > self.laps

    def save(self, record) -> None:
        """Remember `record` (call after writing best.pt)."""
        import json

        from curla_sim.files import atomic_write_text

        self.laps, self.speed = record.laps, record.avg_speed_kmh
        atomic_write_text(self.path, json.dumps(record.as_row(), indent=2))


def train(params: dict, run_dir: Path, resume: bool = False,
          echo: Callable[[str], None] = print) -> int:
    """`curla train --in-process`: the whole run in this process, checkpointing as the graph.

    The same cores, order and checkpoints (runs/NAME/checkpoints/agent.pt, then
    trainer_state.json) as the four-node graph, without ROS and without a bag; a resumed
    run continues from the last checkpoint. Returns 0 when the curriculum is finished;
    SIGINT, SIGTERM and SIGHUP stop it between steps (the last checkpoint stays) and
    return 128 + the signal. The trainer's `workers` parameter runs that many worlds
    (`WorkerLoop`); with several, the episodes in flight at a stop are lost to the resume.
    """
    import signal

    from curla_trainer.launch import Stop, stop_signals
    from curla_trainer.trainer import progress_line

    checkpoint = run_dir / 'checkpoints' / CHECKPOINT_NAME
    best = BestEval.load(run_dir / 'checkpoints' / BEST_NAME)
    loop = build_loop(params, run_dir, resume)
    if resume:
        loop.agent.load(checkpoint)
    workers = WorkerLoop(loop.worlds, loop.encoder, loop.agent, loop.core)

    def on_record(record: EpisodeRecord, states: int, wall_s: float) -> None:
        echo(progress_line(record, loop.core.curriculum, states, wall_s, loop.core.workers))
        if record.evaluation and best.improves(record):
            loop.agent.save(best.path.with_suffix('.pt'))
            best.save(record)
        if loop.core.checkpoint_due:
            loop.agent.save(checkpoint)
            loop.core.save_state()

    with stop_signals():
        try:
            workers.run(on_record)
        except KeyboardInterrupt:
            echo('curla train: interrupted; the last checkpoint stays')
            return 128 + signal.SIGINT
        except Stop as stop:
            echo(f'curla train: {signal.Signals(stop.signum).name}; the last checkpoint stays')
            return 128 + stop.signum
        finally:
            loop.close()
    echo('run finished')
    return 0
