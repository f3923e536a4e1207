"""Run a learning screen: one arm of bench/screens.yaml, in-process, over seeds.

Each seed is `curla train --in-process` on curla.yaml plus the arm's overrides, stage 1
only by default (the curriculum switch at the end of the budget: the empty training lap
is the first goal), evaluating every `--eval-every-steps` steps. A run directory that
already has a checkpoint is resumed, so a screen can be finished over several sessions.
When a run ends, its metrics.csv and params.yaml are copied to OUT/<arm>/seed<N>/; with
`--final-eval` the run's last checkpoint is then evaluated with `curla eval` (deterministic,
from the lap start) on the empty training lap, with 20 cars, on `oval`, `chicane` and
`righty` (the shipped clockwise track file), and each summary is written there as
eval_<block>.json.

    .venv/bin/python bench/screen.py --arm sb3param --seeds 0 1 --jobs 2 --final-eval
"""

import argparse
import copy
import shutil
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from curla_trainer import launch  # noqa: E402
from curla_trainer.errors import ConfigError  # noqa: E402
from curla_trainer.study import load_arms  # noqa: E402

ARMS_FILE = Path(__file__).resolve().parent / 'screens.yaml'
FINAL_BLOCKS = {
    # block: (curla eval arguments, episodes); the empty lap is the same every episode
    'empty': ([], 1),
    'traffic': (['--traffic', '20'], 5),
    'oval': (['--track', 'oval'], 1),
    'chicane': (['--track', 'chicane'], 1),
    'righty': (['--track', str(ROOT / 'curla_sim' / 'tracks' / 'righty.yaml')], 1),
}


def arm_params(arm: str, arms_file: Path = ARMS_FILE) -> dict:
    """curla.yaml with the arm's overrides (a params file for `curla train --params`).

    The arms file is read and checked as the study's arms are (`study.load_arms`).
    """
    arms = load_arms(arms_file)
    if arm not in arms:
        raise ConfigError(f'unknown arm {arm!r}; {arms_file} has {", ".join(arms)}')
    params = copy.deepcopy(launch.load_yaml(launch.DEFAULT_PARAMS))
    for node, overrides in arms[arm].items():
        launch.node_params(params, node).update(overrides)
    return params


def curla(*args: str) -> list[str]:
    """The command line of the `curla` CLI with this interpreter."""
    return [sys.executable, '-m', 'curla_trainer.cli', *args]


def run_seed(args, seed: int) -> int:
    """Train (or resume) one seed, then copy its files and run the final evaluation."""
    name = f'{args.arm}-s{seed}'
    run_dir = Path(args.runs_dir) / name
    out = Path(args.out) / args.arm / f'seed{seed}'
    log = Path(args.runs_dir) / f'{name}.log'
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    if (run_dir / 'trainer_state.json').exists():
        cmd = curla('train', '--in-process', '--resume', str(run_dir),
                    '--total-steps', str(args.total_steps))
    else:
        params_file = Path(args.runs_dir) / f'{name}.params.yaml'
        params_file.write_text(yaml.safe_dump(arm_params(args.arm, Path(args.arms))))
        switch = args.switch_step if args.switch_step is not None else args.total_steps
        cmd = curla('train', '--in-process', '--params', str(params_file), '--run', name,
                    '--runs-dir', str(args.runs_dir), '--agent', args.agent,
                    '--seed', str(seed), '--total-steps', str(args.total_steps),
                    '--switch-step', str(switch),
                    '--eval-every-steps', str(args.eval_every_steps))
    print(f'{name}: {" ".join(cmd[2:])} (log {log})', flush=True)
    with open(log, 'a') as fh:
        code = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
    if code != 0:
        print(f'{name}: curla train exited {code}; see {log}', flush=True)
        return code
    out.mkdir(parents=True, exist_ok=True)
    for file in ('metrics.csv', 'params.yaml'):
        shutil.copy2(run_dir / file, out / file)
    if args.final_eval:
        for block, (extra, episodes) in FINAL_BLOCKS.items():
            target = out / f'eval_{block}.json'
            if target.exists():
                continue
            cmd = curla('eval', '--agent', str(run_dir), '--episodes', str(episodes),
                        '--json', '--out', str(target), *extra)
            with open(log, 'a') as fh:
                code = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT, cwd=ROOT)
            if code != 0:
                print(f'{name}: curla eval ({block}) exited {code}; see {log}', flush=True)
                return code
    print(f'{name}: done -> {out}', flush=True)
    return 0


def main(argv=None) -> int:
    """Run the seeds of one arm, `--jobs` at a time."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--arm', required=True)
    parser.add_argument('--arms', default=str(ARMS_FILE), help='arms file')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1])
    parser.add_argument('--agent', default='curla', choices=('curla', 'onefold', 'sca'))
    parser.add_argument('--total-steps', type=int, default=150_000)
    parser.add_argument('--switch-step', type=int, default=None,
                        help='curriculum switch (default: the budget, stage 1 only)')
    parser.add_argument('--eval-every-steps', type=int, default=15_000)
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--final-eval', action='store_true')
    parser.add_argument('--runs-dir', default=str(ROOT / 'runs' / 'screens'))
    parser.add_argument('--out', default=str(ROOT / 'docs' / 'results' / 'learning'))
    args = parser.parse_args(argv)
    arm_params(args.arm, Path(args.arms))  # an unknown arm fails before anything starts
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        codes = list(pool.map(lambda seed: run_seed(args, seed), args.seeds))
    return max(codes)


if __name__ == '__main__':
    sys.exit(main())
