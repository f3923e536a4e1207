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

`--continue-from ARM0` starts each seed from the end of arm ARM0's run of that seed instead
of from scratch: the run directory is copied (checkpoints, trainer state, metrics), the new
arm's overrides are written into the copy's params.yaml, and the copy is resumed to the new
`--total-steps`. With ARM0's switch at its old budget, the steps past it are stage 2: this
is how a stage-1 policy is screened in traffic. The copy's metrics.csv keeps ARM0's rows.

    .venv/bin/python bench/screen.py --arm sb3param --seeds 0 1 --jobs 2 --final-eval
    .venv/bin/python bench/screen.py --arm sb3boundclip_traffic --continue-from sb3boundclip \
        --total-steps 250000 --seeds 0 1 2 --final-eval
"""

import argparse
import copy
import shutil
import subprocess
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from curla_trainer import launch  # noqa: E402
from curla_trainer.errors import ConfigError  # noqa: E402
from curla_trainer.study import apply_arm, load_arms  # noqa: E402
from curla_trainer.trainer import STATE_FILE, saved_curriculum  # noqa: E402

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
    apply_arm(params, arms[arm])
    return params


def curla(*args: str) -> list[str]:
    """The command line of the `curla` CLI with this interpreter."""
    return [sys.executable, '-m', 'curla_trainer.cli', *args]


def continue_run(source: Path, run_dir: Path, arm: dict) -> None:
    """Copy the run `source` to `run_dir` with the arm's overrides in its params.yaml.

    The paths in the copy's params.yaml are the source's; `curla train --resume` sets them
    to the copy's own.
    """
    if not (source / STATE_FILE).exists():
        raise ConfigError(f'{source} has no {STATE_FILE}: nothing to continue from')
    shutil.copytree(source, run_dir, ignore=shutil.ignore_patterns('tb', 'figures'))
    params = launch.load_yaml(run_dir / 'params.yaml')
    apply_arm(params, arm)
    (run_dir / 'params.yaml').write_text(yaml.safe_dump(params))


def trained_steps(run_dir: Path) -> int:
    """The training steps a run's last checkpoint holds (0 without one)."""
    saved = saved_curriculum(run_dir)
    return 0 if saved is None else saved.state.train_steps


def run_seed(args, seed: int) -> int:
    """Train (or resume) one seed, then copy its files and run the final evaluation."""
    name = f'{args.arm}-s{seed}'
    run_dir = Path(args.runs_dir) / name
    out = Path(args.out) / args.arm / f'seed{seed}'
    log = Path(args.runs_dir) / f'{name}.log'
    mode = ('--no-bag',) if args.graph else ('--in-process',)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    if args.continue_from and not run_dir.exists():
        continue_run(Path(args.runs_dir) / f'{args.continue_from}-s{seed}', run_dir,
                     load_arms(Path(args.arms))[args.arm])
    if trained_steps(run_dir) >= args.total_steps and (out / 'metrics.csv').exists():
        cmd = None  # trained and copied: only final evaluations may be missing
    elif (run_dir / STATE_FILE).exists():
        switch = launch.node_params(launch.load_yaml(run_dir / 'params.yaml'),
                                    'curla_trainer').get('switch_step', 0)
        if 0 < switch < args.total_steps and not args.continue_from:
            print(f'{name}: resumed to {args.total_steps:,} steps, its curriculum switch stays '
                  f'at {switch:,} (a resume keeps its schedule): the steps past it are '
                  'stage 2, in traffic', flush=True)
        cmd = curla('train', *mode, '--resume', str(run_dir),
                    '--total-steps', str(args.total_steps))
    else:
        params_file = Path(args.runs_dir) / f'{name}.params.yaml'
        params_file.write_text(yaml.safe_dump(arm_params(args.arm, Path(args.arms))))
        switch = args.switch_step if args.switch_step is not None else args.total_steps
        cmd = curla('train', *mode, '--params', str(params_file), '--run', name,
                    '--runs-dir', str(args.runs_dir), '--agent', args.agent,
                    '--seed', str(seed), '--total-steps', str(args.total_steps),
                    '--switch-step', str(switch),
                    '--eval-every-steps', str(args.eval_every_steps))
    if cmd is not None:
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


GOAL_LAPS, GOAL_KMH, STABLE_LAPS = 3.0, 55.0, 2.0
"""The empty-lap goal: the 3-lap cap at >= 55 km/h; stable: after the first 3-lap
evaluation, no evaluation below 2 laps."""


def seed_row(seed_dir: Path) -> dict:
    """One seed's figures from its metrics.csv and eval_<block>.json files."""
    import json

    from curla_trainer.metrics import read_records

    records = read_records(seed_dir / 'metrics.csv')
    evals = [r for r in records if r.evaluation]
    first_lap = next((r for r in evals if r.laps >= 1.0), None)
    first_cap = next((i for i, r in enumerate(evals) if r.laps >= GOAL_LAPS - 1e-6), None)
    after = evals[first_cap + 1:] if first_cap is not None else []
    final = {}
    for block in FINAL_BLOCKS:
        path = seed_dir / f'eval_{block}.json'
        if path.exists():
            summary = json.loads(path.read_text())
            final[block] = (summary['laps_mean'], summary['avg_speed_kmh_mean'],
                            summary['collisions_per_km_mean'])
    return {
        # The most, not the last row's: with several workers an evaluation started before
        # the budget's end may be the last row written.
        'steps': max((r.total_steps for r in records), default=0),
        'first_lap_steps': first_lap.total_steps if first_lap else None,
        'first_lap_wall_s': first_lap.wall_time_s if first_lap else None,
        'evals': [(r.total_steps, r.laps, r.avg_speed_kmh) for r in evals],
        'stable': (first_cap is not None and all(r.laps >= STABLE_LAPS for r in after)),
        'final': final,
    }


def _laps(laps: float) -> str:
    return f'{round(laps, 2) + 0.0:.2f}'   # + 0.0: never -0.00


def _final(block: str, figures: tuple | None) -> str:
    if figures is None:
        return '-'
    laps, kmh, per_km = figures
    text = f'{_laps(laps)} ({kmh:.0f})'
    return f'{text} {per_km:.1f}/km' if block == 'traffic' else text


def report(out: Path, arms: Sequence[str]) -> str:
    """A markdown table of every seed of `arms` under `out` (docs/results/learning)."""
    lines = ['| arm | seed | steps | first evaluation lap: steps (wall time) | evaluations: '
             'laps (km/h) at k steps | stable | final: ' + ' / '.join(FINAL_BLOCKS)
             + ' laps (km/h), traffic collisions/km |',
             '|---|---|---|---|---|---|---|']
    for arm in arms:
        for seed_dir in sorted((out / arm).glob('seed*'), key=lambda p: int(p.name[4:])):
            row = seed_row(seed_dir)
            evals = ', '.join(f'{k / 1000:.0f}k {_laps(laps)} ({kmh:.0f})'
                              for k, laps, kmh in row['evals'])
            final = ' / '.join(_final(block, row['final'].get(block)) for block in FINAL_BLOCKS)
            first = row['first_lap_steps']
            first = ('never' if first is None
                     else f'{first:,} ({row["first_lap_wall_s"] / 60:.1f} min)')
            lines.append(f'| {arm} | {seed_dir.name[4:]} | {row["steps"]:,} | '
                         f'{first} | {evals} | '
                         f'{"yes" if row["stable"] else "no"} | {final} |')
    return '\n'.join(lines) + '\n'


def traffic_windows(seed_dir: Path, width: int = 50_000) -> list[dict]:
    """Stage 2's training episodes in windows of `width` steps, from its first one.

    Per window (an episode in the one its last step falls in): episodes, laps an episode,
    km/h (distance over time), collisions (contact events) per km, and how many ended off
    the lane, by a collision or stopped.
    """
    from curla_trainer.metrics import read_records

    records = [r for r in read_records(seed_dir / 'metrics.csv')
               if r.stage >= 2 and not r.evaluation]
    if not records:
        return []
    start = min(r.total_steps - r.steps for r in records)
    windows: dict[int, list] = {}
    for r in records:
        windows.setdefault(max(r.total_steps - 1 - start, 0) // width, []).append(r)
    rows = []
    for k in sorted(windows):
        group = windows[k]
        km = sum(r.distance_m for r in group) / 1000.0
        hours = sum(r.time_s for r in group) / 3600.0
        rows.append({
            'from_steps': start + k * width, 'to_steps': start + (k + 1) * width,
            'episodes': len(group), 'laps': sum(r.laps for r in group) / len(group),
            'kmh': km / hours if hours else 0.0,
            'collisions_per_km': sum(r.collisions for r in group) / km if km else 0.0,
            'off_lane': sum(r.termination.value == 'off_lane' for r in group),
            'collision': sum(r.termination.value == 'collision' for r in group),
            'stopped': sum(r.termination.value == 'stopped' for r in group),
        })
    return rows


def windows_report(out: Path, arms: Sequence[str], width: int = 50_000) -> str:
    """A markdown table of stage 2's training windows (`traffic_windows`) of `arms`."""
    lines = ['| arm | seed | steps | episodes | laps an episode | km/h | collisions/km | '
             'ended off the lane / by a collision / stopped |',
             '|---|---|---|---|---|---|---|---|']
    for arm in arms:
        for seed_dir in sorted((out / arm).glob('seed*'), key=lambda p: int(p.name[4:])):
            for w in traffic_windows(seed_dir, width):
                lines.append(
                    f'| {arm} | {seed_dir.name[4:]} | {w["from_steps"] / 1000:.0f}-'
                    f'{w["to_steps"] / 1000:.0f}k | {w["episodes"]} | {w["laps"]:.2f} | '
                    f'{w["kmh"]:.0f} | {w["collisions_per_km"]:.2f} | '
                    f'{w["off_lane"]} / {w["collision"]} / {w["stopped"]} |')
    return '\n'.join(lines) + '\n'


def main(argv=None) -> int:
    """Run the seeds of one arm, `--jobs` at a time (or, with --report, tabulate arms)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--arm', help='the arm to run')
    parser.add_argument('--report', nargs='+', metavar='ARM',
                        help="print the markdown table of these arms' seeds under --out")
    parser.add_argument('--windows', nargs='+', metavar='ARM',
                        help="print the table of these arms' stage-2 training windows "
                             '(50k steps each) under --out')
    parser.add_argument('--arms', default=str(ARMS_FILE), help='arms file')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1])
    parser.add_argument('--agent', default='curla', choices=('curla', 'onefold', 'sca'))
    parser.add_argument('--total-steps', type=int, default=150_000)
    parser.add_argument('--switch-step', type=int, default=None,
                        help='curriculum switch (default: the budget, stage 1 only)')
    parser.add_argument('--eval-every-steps', type=int, default=15_000)
    parser.add_argument('--continue-from', metavar='ARM0',
                        help="start each seed from the end of ARM0's run of that seed")
    parser.add_argument('--jobs', type=int, default=2)
    parser.add_argument('--graph', action='store_true',
                        help='train through the graph (`curla train --no-bag`, the nodes as '
                             'processes) instead of in-process; use --jobs 1 and a quiet '
                             'machine when the wall time is what is measured')
    parser.add_argument('--final-eval', action='store_true')
    parser.add_argument('--runs-dir', default=str(ROOT / 'runs' / 'screens'))
    parser.add_argument('--out', default=str(ROOT / 'docs' / 'results' / 'learning'))
    args = parser.parse_args(argv)
    if args.report or args.windows:
        if args.report:
            print(report(Path(args.out), args.report), end='')
        if args.windows:
            print(windows_report(Path(args.out), args.windows), end='')
        return 0
    if not args.arm:
        parser.error('give --arm (to run) or --report ARM...')
    arm_params(args.arm, Path(args.arms))  # an unknown arm fails before anything starts
    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        codes = list(pool.map(lambda seed: run_seed(args, seed), args.seeds))
    return max(codes)


if __name__ == '__main__':
    sys.exit(main())
