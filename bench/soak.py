"""Soak: the training graph in lockstep for M minutes; does memory grow, does it slow down?

    python bench/soak.py [--minutes 30] [--warmup-min 3] [--every-s 5] [--json]

Runs `curla train` (four nodes and the recorder: learning, bag, TensorBoard) on its own ROS
domain for `--minutes`, sampling every `--every-s` seconds the resident memory (VmRSS) of each
node process and the lockstep step rate (a probe counting /vehicle/status). After the warm-up it
reports `rss_growth_pct` (total RSS at the end against just after the warm-up) and
`rate_change_pct` (the step rate of the last tenth against the first tenth). Targets: RSS
growth under 5 %, the rate not falling by more than 10 %.
"""

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

NODES = ('sim_node', 'encoder_node', 'agent_node', 'trainer_node', 'recorder_node')


def rss_kb(pid: int) -> int:
    """VmRSS of a process in kB (0 when it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1])
    except FileNotFoundError:
        pass
    return 0


def node_pids(params_file: Path) -> dict[str, int]:
    """pid of each node started with this params file."""
    out = subprocess.run(['pgrep', '-af', '--', f'--params-file {params_file}'],
                         capture_output=True, text=True).stdout
    pids = {}
    for line in out.splitlines():
        pid, cmd = line.split(' ', 1)
        for node in NODES:
            if node in cmd:
                pids[node] = int(pid)
    return pids


def summarize(samples: list[dict], warmup_s: float) -> dict:
    """RSS growth and rate change after the warm-up, from the samples."""
    after = [s for s in samples if s['t'] >= warmup_s]
    if len(after) < 10:
        raise SystemExit(f'only {len(after)} samples after the warm-up; soak longer')
    first, last = after[0], after[-1]
    tenth = max(2, len(after) // 10)

    def rate(chunk):
        return (chunk[-1]['steps'] - chunk[0]['steps']) / (chunk[-1]['t'] - chunk[0]['t'])

    rate_first, rate_last = rate(after[:tenth]), rate(after[-tenth:])
    return {
        'rss_mb_after_warmup': {k: round(v / 1024, 1) for k, v in first['rss_kb'].items()},
        'rss_mb_end': {k: round(v / 1024, 1) for k, v in last['rss_kb'].items()},
        'rss_growth_pct': round(100 * (sum(last['rss_kb'].values())
                                       / sum(first['rss_kb'].values()) - 1), 2),
        'rss_growth_pct_by_node': {
            k: round(100 * (last['rss_kb'][k] / first['rss_kb'][k] - 1), 2)
            for k in first['rss_kb'] if first['rss_kb'][k] and k in last['rss_kb']},
        'steps_per_s_first_tenth': round(rate_first, 1),
        'steps_per_s_last_tenth': round(rate_last, 1),
        'rate_change_pct': round(100 * (rate_last / rate_first - 1), 2),
        'targets': {'rss_growth_pct': '< 5', 'rate_change_pct': '> -10'},
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    parser.add_argument('--minutes', type=float, default=30.0)
    parser.add_argument('--warmup-min', type=float, default=None,
                        help='warm-up (default: a tenth of the soak, at least 1 min)')
    parser.add_argument('--every-s', type=float, default=5.0)
    parser.add_argument('--json', action='store_true')
    args = parser.parse_args()
    warmup_s = 60 * (args.warmup_min if args.warmup_min is not None
                     else max(1.0, args.minutes / 10))

    from curla_trainer import launch
    from curla_trainer.ros.bench import status_probe

    with tempfile.TemporaryDirectory() as tmp, launch.private_domain() as (domain, _):
        tmp = Path(tmp)
        env = {**os.environ, 'ROS_DOMAIN_ID': domain,
               'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        os.environ.update(env)
        argv = [sys.executable, '-m', 'curla_trainer.cli', 'train', '--run', 'soak',
                '--runs-dir', str(tmp / 'runs'), '--bags-dir', str(tmp / 'bags'),
                '--total-steps', str(10**8)]
        train = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL, start_new_session=True)
        params_file = tmp / 'runs' / 'soak' / 'params.yaml'
        samples = []
        try:
            with status_probe('curla_soak_probe') as (executor, count):
                deadline = time.monotonic() + 120
                while count[0] == 0 and time.monotonic() < deadline:
                    executor.spin_once(timeout_sec=0.1)
                if count[0] == 0:
                    raise SystemExit('the graph sent no step in 120 s')
                t0 = time.monotonic()
                next_sample = t0
                end = t0 + 60 * args.minutes
                while time.monotonic() < end:
                    executor.spin_once(timeout_sec=0.05)
                    now = time.monotonic()
                    if now >= next_sample:
                        pids = node_pids(params_file)
                        samples.append({'t': round(now - t0, 2), 'steps': count[0],
                                         'rss_kb': {n: rss_kb(p) for n, p in pids.items()}})
                        if not args.json:
                            total = sum(samples[-1]['rss_kb'].values()) / 1024
                            print(f'{now - t0:7.0f} s  {count[0]:>8} steps  RSS {total:7.1f} MB',
                                  flush=True)
                        next_sample += args.every_s
                    if train.poll() is not None:
                        raise SystemExit(f'curla train exited with {train.returncode}')
        finally:
            if train.poll() is None:
                os.killpg(train.pid, signal.SIGTERM)  # SIGINT may be ignored in background
                try:
                    train.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    os.killpg(train.pid, signal.SIGKILL)
    result = {'minutes': args.minutes, 'warmup_s': warmup_s, 'samples': len(samples),
              **summarize(samples, warmup_s),
              'machine': {'cpus': os.cpu_count(), 'processor': platform.processor(),
                          'load_avg_1min_end': round(os.getloadavg()[0], 2)}}
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
