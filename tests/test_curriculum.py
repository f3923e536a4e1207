"""Curriculum transitions for the three agents, eval cadence, gated switch, start points."""

import json

import pytest

from curla_trainer.curriculum import (
    EVAL_SEED_OFFSET,
    Curriculum,
    CurriculumConfig,
    CurriculumError,
    StartPoints,
    StartPolicy,
    SwitchMode,
)
from curla_trainer.errors import ConfigError
from curla_trainer.rewards import RewardKind

pytestmark = pytest.mark.unit

SMALL = CurriculumConfig(train_episodes=12, switch_episode=6, eval_every=4, traffic=20,
                         base_seed=100)


def run_all(cur, laps=0.0):
    plans = []
    while (plan := cur.next_episode()) is not None:
        plans.append(plan)
        cur.report(plan.episode, plan.evaluation, laps)
    return plans


def test_defaults_are_the_paper():
    cfg = CurriculumConfig()
    assert (cfg.train_episodes, cfg.switch_episode, cfg.eval_every) == (3500, 1500, 10)
    assert cfg.switch_mode is SwitchMode.FIXED and cfg.traffic == 20


def test_unknown_agent_lists_valid_names():
    with pytest.raises(ConfigError, match='valid agents: sca, onefold, curla'):
        Curriculum.from_name('curl')


def test_eval_cadence_and_counts():
    plans = run_all(Curriculum.from_name('curla', SMALL))
    kinds = ''.join('E' if p.evaluation else 'T' for p in plans)
    # 12 training episodes, an evaluation after every 4: none before the first.
    assert kinds == 'TTTTETTTTETTTTE'
    assert [p.episode for p in plans] == list(range(15))
    train = [p for p in plans if not p.evaluation]
    assert [p.train_episode for p in train] == list(range(12))
    assert [p.seed for p in train] == list(range(100, 112))
    evals = [p for p in plans if p.evaluation]
    assert [p.train_episode for p in evals] == [4, 8, 12]
    assert [p.seed for p in evals] == [100 + EVAL_SEED_OFFSET + i for i in range(3)]
    assert all(p.start_s == 0.0 and p.start_policy is StartPolicy.LAP_START for p in evals)


@pytest.mark.parametrize(
    ('name', 'reward', 'stage1', 'stage2'),
    [
        # (traffic, penalty) before and from the switch
        ('sca', RewardKind.SCA, (20, False), (20, False)),
        ('onefold', RewardKind.REVISED, (20, False), (20, True)),
        ('curla', RewardKind.REVISED, (0, False), (20, True)),
    ],
)
def test_agents_at_the_switch(name, reward, stage1, stage2):
    plans = [p for p in run_all(Curriculum.from_name(name, SMALL)) if not p.evaluation]
    before, after = plans[5], plans[6]  # training episodes 5 and 6; the switch is at 6
    assert (before.stage, after.stage) == (1, 2)
    assert all(p.reward is reward for p in plans)
    assert (before.traffic, before.penalty) == stage1
    assert (after.traffic, after.penalty) == stage2
    assert [p.stage for p in plans] == [1] * 6 + [2] * 6


def test_eval_runs_in_the_current_stage():
    plans = run_all(Curriculum.from_name('curla', SMALL))
    evals = [p for p in plans if p.evaluation]
    assert [(p.stage, p.traffic, p.penalty) for p in evals] == [
        (1, 0, False), (2, 20, True), (2, 20, True)]


@pytest.mark.parametrize(('share', 'stage2_traffic'), [
    (1.0, [20] * 6),
    (0.5, [0, 20, 0, 20, 0, 20]),   # training episodes 6..11: k odd has cars
    (1 / 3, [0, 0, 20, 0, 0, 20]),  # k = 8 and 11: floor((k+1)/3) steps up
    (0.0, [0] * 6),
])
def test_traffic_share_spreads_stage2_traffic(share, stage2_traffic):
    cfg = CurriculumConfig(train_episodes=12, switch_episode=6, eval_every=4, traffic=20,
                           base_seed=100, traffic_share=share)
    plans = run_all(Curriculum.from_name('curla', cfg))
    train = [p for p in plans if not p.evaluation]
    assert [p.traffic for p in train[:6]] == [0] * 6  # stage 1 stays empty
    assert [p.traffic for p in train[6:]] == stage2_traffic
    assert all(p.penalty for p in train[6:])  # the stage's reward, cars or not
    # Evaluations keep the stage's traffic whatever the share.
    assert [p.traffic for p in plans if p.evaluation] == [0, 20, 20]


def test_traffic_share_applies_from_episode_one_for_onefold():
    cfg = CurriculumConfig(train_episodes=4, switch_episode=2, eval_every=0, traffic=5,
                           traffic_share=0.5)
    plans = run_all(Curriculum.from_name('onefold', cfg))
    assert [p.traffic for p in plans] == [0, 5, 0, 5]


@pytest.mark.parametrize('share', [-0.1, 1.5, float('nan')])
def test_traffic_share_outside_unit_interval_is_refused(share):
    with pytest.raises(ConfigError, match='traffic_share must be in'):
        CurriculumConfig(traffic_share=share)


def test_no_eval_when_eval_every_is_zero():
    cfg = CurriculumConfig(train_episodes=3, switch_episode=2, eval_every=0)
    assert [p.evaluation for p in run_all(Curriculum.from_name('sca', cfg))] == [False] * 3


def gated(**kw):
    base = dict(train_episodes=40, switch_episode=30, eval_every=2, switch_mode='gated',
                gate_laps=0.5, gate_window=2, gate_min_episode=4)
    base.update(kw)
    return Curriculum.from_name('curla', CurriculumConfig(**base))


def drive(cur, eval_laps):
    """Run until finished; evaluation laps come from the list in order."""
    laps = iter(eval_laps)
    stages = []
    while (plan := cur.next_episode()) is not None:
        if not plan.evaluation:
            stages.append(plan.stage)
        cur.report(plan.episode, plan.evaluation, next(laps, 0.0) if plan.evaluation else 2.0)
    return stages


def test_gated_switch_on_performance():
    cur = gated()
    # Rounds after 2, 4, 6, 8 training episodes: laps 0.9, 0.1, 0.6, 0.5.
    # Window of 2 means: -, 0.5 (train_done 4 >= min 4: switch after round 2).
    stages = drive(cur, [0.9, 0.1, 0.6, 0.5])
    assert cur.state.switched_at == 4
    assert stages[:4] == [1] * 4 and set(stages[4:]) == {2}


def test_gated_switch_respects_min_episode_and_falls_back():
    cur = gated(gate_min_episode=8)
    drive(cur, [0.9, 0.9, 0.9, 0.9])
    assert cur.state.switched_at == 8  # the gate passes from round 2, allowed from 8 on
    cur = gated(gate_laps=5.0)
    stages = drive(cur, [1.0] * 40)
    assert cur.state.switched_at == 30  # never reached 5 laps: the fixed fallback
    assert stages.index(2) == 30


def test_report_must_match_the_plan():
    cur = Curriculum.from_name('sca', SMALL)
    with pytest.raises(CurriculumError, match='does not match'):
        cur.report(0, True, 0.0)
    cur.report(0, False, 0.0)
    assert cur.next_episode().episode == 1


def test_state_round_trips_through_json_mid_run():
    cur = Curriculum.from_name('onefold', SMALL, track_length_m=1000.0)
    for _ in range(7):
        plan = cur.next_episode()
        cur.begin(plan)
        cur.observe_laps(0.12)
        cur.report(plan.episode, plan.evaluation, 0.12)
    text = cur.to_json()
    json.loads(text)
    again = Curriculum.from_json(text, track_length_m=1000.0)
    assert again.to_dict() == cur.to_dict()
    assert again.next_episode() == cur.next_episode()
    assert run_all(again) == run_all(cur)


def test_state_version_checked():
    data = Curriculum.from_name('sca').to_dict()
    data['version'] = 99
    with pytest.raises(CurriculumError, match='version'):
        Curriculum.from_dict(data)


def test_start_points_checkpoint_rule():
    sp = StartPoints(StartPolicy.CHECKPOINT, 50.0, track_length_m=1000.0)
    assert sp.begin_episode(evaluation=False) == 0.0
    sp.observe(0.049)   # 49 m: no checkpoint yet
    assert sp.checkpoint_s == 0.0
    sp.observe(0.1234)  # 123.4 m -> 100 m
    assert sp.checkpoint_s == 100.0
    assert sp.begin_episode(evaluation=True) == 0.0      # evaluation: lap start
    sp.observe(0.9)                                # ignored in evaluation
    assert sp.checkpoint_s == 100.0
    assert sp.begin_episode(evaluation=False) == 100.0   # training resumes at the checkpoint
    sp.observe(0.95)                               # 100 + 950 = 1050 m -> 1050
    sp.observe(0.5)                                # fell back (reversing): kept
    assert sp.checkpoint_s == 1050.0
    assert sp.begin_episode(evaluation=False) == 50.0    # wrapped at the lap length


def test_start_points_off_is_lap_start():
    sp = StartPoints('lap_start', 50.0, track_length_m=1000.0)
    sp.begin_episode(evaluation=False)
    sp.observe(0.5)
    assert sp.begin_episode(evaluation=False) == 0.0


def test_curriculum_plans_training_start_at_checkpoint():
    cur = Curriculum.from_name('curla', SMALL, track_length_m=1000.0)
    plan = cur.next_episode()
    cur.begin(plan)
    cur.observe_laps(0.26)  # 260 m -> 250 m
    cur.report(plan.episode, plan.evaluation, 0.26)
    assert cur.next_episode().start_s == 250.0
    assert cur.state.checkpoint_s == 250.0


def test_plan_builds_its_reward():
    plan = Curriculum.from_name('curla', SMALL).next_episode()
    reward = plan.step_reward()
    assert reward.kind is RewardKind.REVISED and reward.penalty is False
    assert reward(0.0, 0.0, 60.0, 1e4) == pytest.approx(1.0)  # no penalty in stage 1
    fields = plan.record_fields()
    assert fields['agent'] == 'curla' and fields['traffic'] == 0


def test_pure_loop_end_to_end(tmp_path):
    """The trainer's per-step calls, with a fake ego at 36 km/h on a 120 m lap."""
    from curla_trainer.episode import EpisodeTracker, StepStatus
    from curla_trainer.metrics import MetricsWriter, read_records

    cfg = CurriculumConfig(train_episodes=2, switch_episode=1, eval_every=2, traffic=20)
    cur = Curriculum.from_name('curla', cfg, track_length_m=120.0)
    tracker = EpisodeTracker()
    with MetricsWriter(tmp_path / 'metrics.csv') as writer:
        while (plan := cur.next_episode()) is not None:
            cur.begin(plan)
            tracker.reset()
            reward_fn = plan.step_reward()
            k = 0
            while True:
                t = 0.1 * k
                status = StepStatus(t, 36.0, 0.0, 10.0 * t / 120.0, 0.0)
                reason = tracker.check(status)
                r = 0.0 if k == 0 else reward_fn(0.0, 0.0, 36.0, 0.0, terminal=reason)
                outcome = tracker.step(status._replace(reward=r))
                if not plan.evaluation:
                    cur.observe_laps(status.laps)
                if outcome.done:
                    break
                k += 1
            rec = tracker.record(**plan.record_fields())
            writer.write(rec)
            cur.report(rec.episode, rec.evaluation, rec.laps)
    rows = read_records(tmp_path / 'metrics.csv')
    # 3 laps of 120 m at 10 m/s: 36 s, 360 transitions of reward 11/15
    # (eq 8 figure at 36 km/h: 0.5 + 0.5 * 21 / 45).
    assert [(r.evaluation, r.stage, r.traffic, r.steps) for r in rows] == [
        (False, 1, 0, 360), (False, 2, 20, 360), (True, 2, 20, 360)]
    assert all(r.termination.value == 'laps_done' for r in rows)
    assert rows[0].episode_return == pytest.approx(264.0)
    assert rows[0].distance_m == pytest.approx(360.0)
    assert rows[0].avg_speed_kmh == pytest.approx(36.0)
    # Episode 0 reached 360 m -> checkpoint 350 m -> start 350 % 120 = 110 m.
    assert [r.start_s for r in rows] == [0.0, pytest.approx(110.0), 0.0]


def test_traffic_share_is_a_trainer_parameter():
    from curla_trainer.trainer import TRAINER_PARAMS, trainer_config

    assert TRAINER_PARAMS['traffic_share'] == 1.0
    assert trainer_config({'traffic_share': 0.25}).curriculum.traffic_share == 0.25
