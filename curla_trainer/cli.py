"""The one `curla` command line: each package registers its own subcommands.

Registration functions only add parsers; heavy imports (torch, pybullet, rclpy) happen
inside the handlers, so `curla --help` stays fast.
"""

import argparse
import importlib
import sys

# (module, function) pairs that add subcommands to the top-level parser.
_REGISTRARS = (
    ('curla_sim.cli', 'register'),
    ('curla_agent.cli', 'register'),
    ('curla_trainer.commands', 'register'),
)

_PROJECT_PACKAGES = ('curla_sim', 'curla_agent', 'curla_trainer')


def is_project_error(exc: BaseException) -> bool:
    """An error of ours (a one-line message for the user), not a bug to show in full."""
    return type(exc).__module__.split('.')[0] in _PROJECT_PACKAGES


def build_parser() -> argparse.ArgumentParser:
    """Build the full `curla` parser from every package's registrar."""
    parser = argparse.ArgumentParser(
        prog='curla', description='CuRLA-ROS: curriculum PPO + VAE driving on ROS 2 Jazzy.'
    )
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    for module_name, func_name in _REGISTRARS:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue  # a package that has no commands yet
        getattr(module, func_name)(subparsers)
    return parser


def main(argv=None) -> int:
    """Entry point of the `curla` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, 'handler', None)
    if handler is None:
        parser.print_help()
        return 2
    try:
        return int(handler(args) or 0)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except Exception as exc:  # project errors become one line, others re-raise
        if not is_project_error(exc):
            raise
        print(f'curla {args.command}: error: {exc}', file=sys.stderr)
        return 1


if __name__ == '__main__':
    sys.exit(main())
