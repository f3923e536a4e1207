"""Several of the graph's nodes in one process: `python -m curla_trainer.ros.composed`.

`curla train --compose` starts the lockstep nodes this way instead of one process each
(ROS 2's composition, for rclpy): `composed curla_sim curla_encoder curla_agent
curla_trainer --ros-args --params-file FILE` creates those nodes, under their own names,
in one context and spins them on one SingleThreadedExecutor. Only one node of a lockstep
chain computes at a time, so one thread loses nothing, and a message between two of its
nodes no longer wakes another process. With the trainer among them the process ends as
the trainer's does (exit 0 once the curriculum is finished, 1 if stopped before); a
worker's pair (`curla_sim curla_encoder` under `-r __ns:=/w1`) runs until stopped.
"""

import sys

NODE_CLASSES = {
    'curla_sim': ('curla_sim.ros.sim_node', 'SimNode'),
    'curla_encoder': ('curla_agent.ros.encoder_node', 'EncoderNode'),
    'curla_agent': ('curla_agent.ros.agent_node', 'AgentNode'),
    'curla_trainer': ('curla_trainer.ros.trainer_node', 'TrainerNode'),
}
"""The nodes a composed process can hold: name -> (module, class)."""

USAGE = (f'usage: python -m curla_trainer.ros.composed NODE [NODE ...] --ros-args ...; '
         f'NODE is one of {", ".join(NODE_CLASSES)}')


def parse_nodes(argv: list[str]) -> list[str]:
    """The node names before `--ros-args`: known, each at most once, at least one."""
    names = argv[:argv.index('--ros-args')] if '--ros-args' in argv else list(argv)
    unknown = [name for name in names if name not in NODE_CLASSES]
    if not names or unknown or len(set(names)) != len(names):
        why = (f'unknown node(s) {", ".join(unknown)}' if unknown
               else 'a node named twice' if names else 'no node given')
        raise SystemExit(f'{why}\n{USAGE}')
    return names


def main(argv: list[str] | None = None) -> None:
    """Create the named nodes and spin them until done.

    With the agent among them torch gets one thread, as the agent's own process does.
    """
    import importlib

    import torch

    from curla_sim.ros.common import run_nodes

    argv = sys.argv[1:] if argv is None else argv
    names = parse_nodes(argv)
    ros_args = argv[len(names):]
    if 'curla_agent' in names:
        torch.set_num_threads(1)
    classes = [getattr(importlib.import_module(module), cls)
               for module, cls in (NODE_CLASSES[name] for name in names)]
    finished = None
    if 'curla_trainer' in names:
        from curla_trainer.ros.trainer_node import UntilFinished

        finished = UntilFinished(names.index('curla_trainer'))
    run_nodes(classes, args=[sys.argv[0], *ros_args], finished=finished)
    if finished is not None and not finished.done:
        sys.exit(1)


if __name__ == '__main__':
    main()
