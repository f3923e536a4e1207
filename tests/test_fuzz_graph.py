"""A foreign publisher floods every topic the nodes subscribe to: the run must not notice.

`curla train` runs the same short training twice in one ROS domain, the second time with
tests/fuzz_publisher.py publishing malformed, stale, duplicate and other-episode messages
at ~10x the step rate. The nodes drop and count them (each node logs its counts at exit);
metrics.csv must equal the clean run's in every column but wall_time_s.
"""

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.graph

FUZZER = Path(__file__).resolve().parent / 'fuzz_publisher.py'
NODES = ('curla_sim', 'curla_encoder', 'curla_agent', 'curla_trainer')
TRAIN = ['--total-steps', '300', '--max-episode-steps', '100', '--eval-every', '0',
         '--no-bag', '--seed', '3', '--runs-dir', 'runs']


@pytest.fixture
def env():
    # Explicit, so both runs and the fuzzer share one domain whatever the launcher's default.
    domain = os.environ.get('ROS_DOMAIN_ID') or str(101 + os.getpid() % 100)
    return {**os.environ, 'ROS_DOMAIN_ID': domain, 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}


def _train(name, cwd, env):
    return subprocess.run([sys.executable, '-m', 'curla_trainer.cli', 'train', '--run', name,
                           *TRAIN], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=240)


def _rows(run):
    with open(run / 'metrics.csv', newline='') as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        row.pop('wall_time_s')
    return rows


def _typed(row: dict) -> tuple[dict, dict]:
    """A metrics row as (its text fields, its numbers as floats)."""
    text, numbers = {}, {}
    for key, value in row.items():
        try:
            numbers[key] = float(value)
        except ValueError:
            text[key] = value
    return text, numbers


def _logs(run):
    return {node: (run / 'logs' / f'{node}.log').read_text() for node in NODES}


def _summary(log):
    lines = [line for line in log.splitlines() if ']: dropped nothing' in line
             or ']: dropped: ' in line]
    assert len(lines) == 1, lines
    return lines[0].split(']: ', 1)[1]


def test_a_flood_of_bad_and_wrong_messages_changes_no_transition(tmp_path, env):
    clean = _train('clean', tmp_path, env)
    assert clean.returncode == 0, clean.stdout + clean.stderr

    fuzzer = subprocess.Popen([sys.executable, str(FUZZER), '--rate', '300', '--seed', '0'],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)
    try:
        assert fuzzer.stdout.readline().strip() == 'fuzzer ready'
        fuzzed = _train('fuzzed', tmp_path, env)
    finally:
        fuzzer.send_signal(signal.SIGTERM)
        out, err = fuzzer.communicate(timeout=30)
    assert fuzzed.returncode == 0, fuzzed.stdout + fuzzed.stderr
    sent = json.loads(out.strip().splitlines()[-1])
    assert fuzzer.returncode == 0, err

    runs = tmp_path / 'runs'
    logs = _logs(runs / 'fuzzed')
    for node, log in logs.items():
        assert 'Traceback' not in log, (node, log[-3000:])
    # The same episodes, field for field (the flood only costs time). Times and distances
    # come from the sim's clock in float seconds, and a run whose first step 0 the watchdog
    # asked again (under load) has its clock one reset later: the same transitions then
    # give those sums in another last bit, so floats compare to 1e-9.
    clean_rows, fuzzed_rows = _rows(runs / 'clean'), _rows(runs / 'fuzzed')
    trainer_lines = '\n'.join(
        line for line in logs['curla_trainer'].splitlines() if 'dropped' not in line)
    assert len(fuzzed_rows) == len(clean_rows), trainer_lines
    for fuzzed_row, clean_row in zip(fuzzed_rows, clean_rows, strict=True):
        (f_text, f_numbers), (c_text, c_numbers) = _typed(fuzzed_row), _typed(clean_row)
        assert f_text == c_text, trainer_lines
        assert f_numbers == pytest.approx(c_numbers, rel=1e-9, abs=1e-12), trainer_lines

    # Every kind went out, at about 10x the step rate in all.
    steps = sum(int(r['steps']) + 1 for r in clean_rows)
    assert all(n > 0 for n in sent.values()) and sum(sent.values()) > 10 * steps, sent
    # Each node counted what it dropped and logged the counts at exit.
    summaries = {node: _summary(log) for node, log in logs.items()}
    expected = {
        'curla_sim': ('control missing fields', 'control not finite', 'control out of range',
                      'control malformed', 'control stale stamp', 'control duplicate',
                      'control future stamp'),
        'curla_encoder': ('image wrong size', 'image wrong encoding', 'image truncated',
                          'image malformed', 'image duplicate'),
        'curla_agent': ('latent wrong size', 'latent wrong encoding', 'latent truncated',
                        'latent not finite', 'latent stale stamp', 'latent duplicate',
                        'status missing fields', 'status not finite', 'status out of range',
                        'status malformed', 'status stale stamp', 'reward missing fields',
                        'reward not finite', 'reward out of range', 'reward stale stamp'),
        # Not 'status wrong stamp': the fuzzer's copy of a status (a stamp off the grid) is
        # dropped for that only if it beats the real one to the trainer, a race the trainer
        # usually wins on a quiet machine; test_drops covers the reason itself.
        'curla_trainer': ('status missing fields', 'status not finite', 'status out of range',
                          'status malformed', 'status duplicate', 'status stale step',
                          'status wrong episode'),
    }
    for node, reasons in expected.items():
        assert summaries[node].startswith('dropped: ')
        missing = [r for r in reasons if f'{r} ' not in summaries[node]]
        assert not missing, (node, missing, summaries[node])
    # The clean run dropped nothing of its own (a step 0 restarted at start-up aside).
    clean_logs = _logs(runs / 'clean')
    if 'restarting the episode' not in clean_logs['curla_trainer']:
        assert {node: _summary(log) for node, log in clean_logs.items()} == {
            node: 'dropped nothing' for node in NODES}
