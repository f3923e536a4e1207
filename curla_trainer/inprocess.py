"""The whole lockstep loop in one process, without ROS: world, encoder, agent, trainer.

The same cores as the graph, called in the graph's order (sim -> encoder -> trainer ->
agent -> sim), so it is the reference the graph is measured and checked against.
"""

import time
from collections.abc import Callable
from pathlib import Path
from typing import NamedTuple

from curla_sim.track import DEFAULT_TRACK
from curla_sim.types import Control, EpisodeConfig
from curla_sim.world import World
from curla_trainer.episode import EpisodeRecord
from curla_trainer.trainer import TrainerCore


def run_episode(world: World, encoder, agent, core: TrainerCore,
                max_steps: int | None = None) -> tuple[EpisodeRecord | None, int]:
    """Run the core's next episode to its end (or `max_steps` states); (record, states).

    An evaluation episode acts with its plan's `eval_action` ('' = the agent's own).
    """
    from curla_agent.online import AgentMode

    plan = core.next_plan()
    if plan is None:
        return None, 0
    core.begin(plan)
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
        action = agent.on_step(latent, res.status.measurements(), decision.reward,
                               decision.done, res.step, truncated=decision.truncated).action
        states += 1
        if decision.done:
            return decision.record, states
        if max_steps is not None and states >= max_steps:
            return core.abort(), states
        res = world.step(Control(float(action[0]), float(action[1])))


def run_steps(world: World, encoder, agent, core: TrainerCore, steps: int,
              on_record: Callable[[EpisodeRecord], None] | None = None) -> float:
    """Run episodes until `steps` states were processed; returns states per second."""
    done, t0 = 0, time.perf_counter()
    while done < steps:
        record, n = run_episode(world, encoder, agent, core, max_steps=steps - done)
        done += n
        if record is not None and on_record is not None:
            on_record(record)
        if n == 0:
            break
    return done / (time.perf_counter() - t0)


CHECKPOINT_NAME = 'agent.pt'
"""The agent checkpoint in runs/NAME/checkpoints/ (the agent node writes the same file)."""


class Loop(NamedTuple):
    """The four cores of one run, wired as the graph wires them."""

    world: World
    encoder: object
    agent: object
    core: TrainerCore


def build_loop(params: dict, run_dir: Path | None = None, resume: bool = False,
               agent=None, curriculum=None) -> Loop:
    """The cores of a resolved params file (as `curla train` writes it), in one process.

    `agent` replaces the one the agent parameters describe (e.g. a loaded policy), and
    `curriculum` the trainer's schedule (e.g. an evaluation schedule).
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
    if agent is None:
        ppo, online = agent_configs(agent_p)  # it reads its own keys, the node's are ignored
        agent = OnlineAgent(ppo, online, AgentMode.TRAIN)
    config = trainer_config(trainer_p, switches_eval_action=True)  # run_episode does
    world = World(SimConfig.from_params({**sim_p, 'track': trainer_p.get('track', DEFAULT_TRACK)}))
    try:
        if resume:
            core = TrainerCore.resume(config, world.track.length, run_dir)
        else:
            curriculum = curriculum or evaluation_schedule(trainer_p, world.track.length)
            core = TrainerCore(config, world.track.length, run_dir, curriculum=curriculum)
    except BaseException:
        world.close()
        raise
    return Loop(world, encoder, agent, core)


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

    def improves(self, record) -> bool:
        """More laps, or as many (within 1e-6) at a higher average speed."""
        if abs(record.laps - self.laps) <= 1e-6:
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
    return 128 + the signal.
    """
    import signal

    from curla_trainer.launch import Stop, stop_signals
    from curla_trainer.trainer import progress_line

    checkpoint = run_dir / 'checkpoints' / CHECKPOINT_NAME
    best = BestEval.load(run_dir / 'checkpoints' / BEST_NAME)
    loop = build_loop(params, run_dir, resume)
    if resume:
        loop.agent.load(checkpoint)
    with stop_signals():
        try:
            while not loop.core.finished:
                t0 = time.perf_counter()
                record, states = run_episode(loop.world, loop.encoder, loop.agent, loop.core)
                if record is None:
                    break
                echo(progress_line(record, loop.core.curriculum, states,
                                   time.perf_counter() - t0))
                if record.evaluation and best.improves(record):
                    loop.agent.save(best.path.with_suffix('.pt'))
                    best.save(record)
                if loop.core.checkpoint_due:
                    loop.agent.save(checkpoint)
                    loop.core.save_state()
        except KeyboardInterrupt:
            echo('curla train: interrupted; the last checkpoint stays')
            return 128 + signal.SIGINT
        except Stop as stop:
            echo(f'curla train: {signal.Signals(stop.signum).name}; the last checkpoint stays')
            return 128 + stop.signum
        finally:
            loop.core.close()
            loop.world.close()
    echo('run finished')
    return 0
