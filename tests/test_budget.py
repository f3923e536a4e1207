"""Step budgets: the schedule, the cut episode, the cumulative count, resume; EvalSchedule."""

import dataclasses

import pytest

from curla_trainer.curriculum import (
    EVAL_SEED_OFFSET,
    Curriculum,
    CurriculumConfig,
    CurriculumError,
    EvalSchedule,
    StartPolicy,
)
from curla_trainer.episode import (
    EpisodeRecord,
    EpisodeRules,
    EpisodeTracker,
    StepStatus,
    Termination,
    step_status,
)
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import COLUMNS, LATER_COLUMNS, MetricsWriter, read_records
from curla_trainer.rewards import RewardConfig
from curla_trainer.trainer import (
    TRAINER_PARAMS,
    TrainerConfig,
    TrainerCore,
    evaluation_schedule,
    progress_line,
    trainer_config,
)

pytestmark = pytest.mark.unit

# 36 km/h on the lane centre, heading along it: eq 2 gives 0.5 + 0.5 * 21 / 45 = 11/15 a
# step in either stage (no contact, so no collision penalty).
STEP_REWARD = 11 / 15
LAP_M = 1000.0


def snapshot(cur):
    """(eval_due, stage, finished, steps_left, train_steps) of a curriculum."""
    return (cur.eval_due, cur.stage, cur.finished, cur.steps_left, cur.state.train_steps)


# -- the curriculum's step budget -------------------------------------------------------


def test_budget_schedule_hand_computed():
    cfg = CurriculumConfig(total_steps=1000, eval_every_steps=400, base_seed=10)
    assert cfg.step_budget and cfg.switch_at_step == 429  # round(1000 * 1500 / 3500)
    cur = Curriculum.from_name('curla', cfg, track_length_m=LAP_M)
    assert snapshot(cur) == (False, 1, False, 1000, 0)

    plan = cur.next_episode()
    assert (plan.episode, plan.evaluation, plan.stage, plan.seed, plan.traffic) == (
        0, False, 1, 10, 0)
    cur.report(0, False, 0.1, steps=300)
    assert snapshot(cur) == (False, 1, False, 700, 300)       # 300 // 400 = 0 rounds owed

    cur.report(1, False, 0.1, steps=128)
    assert snapshot(cur) == (True, 1, False, 572, 428)        # 428 // 400 = 1 round owed
    plan = cur.next_episode()
    assert (plan.episode, plan.evaluation, plan.train_episode, plan.stage, plan.traffic,
            plan.penalty, plan.seed, plan.start_s) == (
        2, True, 2, 1, 0, False, 10 + EVAL_SEED_OFFSET, 0.0)  # evaluated in stage 1
    cur.report(2, True, 0.2)
    assert snapshot(cur) == (False, 1, False, 572, 428)       # evaluation steps are free

    cur.report(3, False, 0.1, steps=1)
    assert snapshot(cur) == (False, 2, False, 571, 429)       # 429 >= 429: stage 2
    assert cur.state.switched_at == 3                         # after 3 training episodes

    plan = cur.next_episode()
    assert (plan.episode, plan.evaluation, plan.seed, plan.traffic, plan.penalty) == (
        4, False, 13, 20, True)
    cur.report(4, False, 0.3, steps=450)
    assert snapshot(cur) == (True, 2, False, 121, 879)        # 879 // 400 = 2 > 1 round
    plan = cur.next_episode()
    assert (plan.episode, plan.evaluation, plan.stage, plan.traffic, plan.seed) == (
        5, True, 2, 20, 11 + EVAL_SEED_OFFSET)

    cur.report(5, True, 0.3)
    cur.report(6, False, 0.3, steps=121)
    # The budget is spent; 1000 // 400 = 2 rounds owed and done: no evaluation at the end.
    assert snapshot(cur) == (False, 2, True, 0, 1000)
    assert cur.next_episode() is None
    assert (cur.state.train_done, cur.state.evals_done, cur.state.episodes_done) == (5, 2, 7)


def test_an_episode_over_two_eval_marks_owes_two_rounds_back_to_back():
    # Current behaviour: rounds owed = train_steps // eval_every_steps, so one long episode
    # that passes two marks is followed by two evaluation rounds of the same policy.
    cur = Curriculum.from_name('sca', CurriculumConfig(total_steps=1000, eval_every_steps=100))
    cur.report(0, False, 0.0, steps=250)
    kinds = []
    while cur.eval_due:
        plan = cur.next_episode()
        kinds.append((plan.episode, plan.evaluation, plan.seed))
        cur.report(plan.episode, plan.evaluation, 0.0)
    assert kinds == [(1, True, EVAL_SEED_OFFSET), (2, True, EVAL_SEED_OFFSET + 1)]
    assert cur.next_episode().evaluation is False


def test_explicit_switch_step_and_fraction():
    assert CurriculumConfig(total_steps=1000, switch_step=100).switch_at_step == 100
    assert CurriculumConfig(total_steps=1000, switch_fraction=0.25).switch_at_step == 250
    assert CurriculumConfig(total_steps=10, switch_fraction=0.0).switch_at_step == 0
    # switch at step 0: stage 2 from the first episode
    assert Curriculum.from_name('curla', CurriculumConfig(
        total_steps=10, switch_fraction=0.0)).next_episode().stage == 2
    with pytest.raises(ConfigError, match=r'switch_step \(1001\) is beyond total_steps'):
        CurriculumConfig(total_steps=1000, switch_step=1001)
    with pytest.raises(ConfigError, match='switch_fraction must be in'):
        CurriculumConfig(total_steps=1000, switch_fraction=1.5)


@pytest.mark.parametrize('budget', ['steps', 'episodes'])
def test_a_switch_at_the_end_of_the_budget_never_happens_until_the_budget_grows(budget):
    # A screen of stage 1 puts the switch at its budget; the round owed at the end must
    # evaluate the stage-1 policy on the empty lap, not in stage 2's traffic.
    if budget == 'steps':
        cfg = CurriculumConfig(total_steps=100, switch_step=100, eval_every_steps=100)
    else:
        cfg = CurriculumConfig(train_episodes=1, switch_episode=1, eval_every=1)
    cur = Curriculum.from_name('curla', cfg)
    cur.report(0, False, 0.5, steps=100)
    plan = cur.next_episode()
    assert (plan.evaluation, plan.stage, plan.traffic, plan.penalty) == (True, 1, 0, False)
    cur.report(plan.episode, True, 0.5)
    assert cur.finished and cur.state.switched_at is None and cur.stage == 1
    # Resumed to a larger budget (a stage-2 continuation), it switches at once.
    larger = (dataclasses.replace(cfg, total_steps=200) if budget == 'steps'
              else dataclasses.replace(cfg, train_episodes=2))
    again = Curriculum(cur.agent, larger, cur.saved_state())
    assert again.state.switched_at == 1 and again.next_episode().stage == 2


def test_episode_budget_ignores_steps_and_has_no_steps_left():
    cur = Curriculum.from_name('curla', CurriculumConfig(train_episodes=2, switch_episode=1,
                                                         eval_every=0))
    assert cur.steps_left is None
    cur.report(0, False, 0.0, steps=5000)
    assert (cur.stage, cur.finished, cur.state.train_steps) == (2, False, 5000)
    cur.report(1, False, 0.0, steps=1)
    assert cur.finished


def test_train_steps_round_trip_through_json():
    cfg = CurriculumConfig(total_steps=1000, eval_every_steps=400)
    cur = Curriculum.from_name('curla', cfg)
    cur.report(0, False, 0.0, steps=430)
    again = Curriculum.from_json(cur.to_json())
    assert again.state.train_steps == 430 and again.stage == 2 and again.eval_due
    assert again.steps_left == 570


# -- the episode tracker's limit --------------------------------------------------------


def states(n, t0=0.0):
    return [StepStatus(t0 + 0.05 * k, 36.0, 0.0, 0.001 * k) for k in range(n)]


def test_tracker_step_limit_ends_at_state_3_with_budget():
    tr = EpisodeTracker()
    tr.reset(step_limit=3)
    out = [tr.step(s) for s in states(3)]
    assert not any(o.done for o in out)
    last = states(4)[3]
    assert tr.check(last) is Termination.BUDGET and not tr.done  # check changes nothing
    outcome = tr.step(last)
    assert (outcome.done, outcome.reason, outcome.step) == (True, Termination.BUDGET, 3)
    assert tr.steps == 3
    assert not Termination.BUDGET.is_terminal_state and not Termination.BUDGET.is_failure
    # A plain reset forgets the limit.
    tr.reset()
    assert not any(tr.step(s).done for s in states(50))


def test_step_cap_wins_over_the_budget_when_both_fall_on_one_state():
    tr = EpisodeTracker(EpisodeRules(max_steps=3))
    tr.reset(step_limit=3)
    assert [tr.step(s).reason for s in states(4)] == [None, None, None, Termination.STEP_CAP]
    tr.reset(step_limit=2)
    assert [tr.step(s).reason for s in states(3)] == [None, None, Termination.BUDGET]
    # A task ending on the limit's state is the task's (laps beat the budget).
    tr = EpisodeTracker(EpisodeRules(laps_to_finish=0.002))
    tr.reset(step_limit=2)
    assert [tr.step(s).reason for s in states(3)] == [None, None, Termination.LAPS_DONE]


def test_step_status_converts_the_stamp_and_values():
    status = {'speed_kmh': 36, 'd': -1, 'laps': 0.5, 'collision_intensity': 2}
    assert step_status(status, 1_500_000_000, 0.25) == StepStatus(1.5, 36.0, -1.0, 0.5, 2.0,
                                                                  0.25)


# -- the trainer core under a budget ----------------------------------------------------


def fake_status(k):
    return {'alpha': 0.0, 'd': 0.0, 'speed_kmh': 36.0, 'collision_intensity': 0.0,
            'laps': 0.0005 * k}


def run_core(core, episodes=None, on_record=None):
    """Run the core's episodes on the fake stream; [(record, [decisions])]."""
    out = []
    while (plan := core.next_plan()) is not None and (episodes is None or len(out) < episodes):
        core.begin(plan)
        decisions = []
        k = 0
        while True:
            decisions.append(core.on_step(fake_status(k), k * 50_000_000))
            if decisions[-1].done:
                break
            k += 1
        out.append((decisions[-1].record, decisions))
        if on_record is not None:
            on_record(decisions[-1].record)
    return out


def budget_config(**kw):
    cur = CurriculumConfig(total_steps=100, eval_every_steps=50, switch_step=60, base_seed=3)
    return TrainerConfig(agent='curla', curriculum=cur, rules=EpisodeRules(max_steps=40),
                         tensorboard=False, checkpoint_every=2, **kw)


# Episodes of the fake stream with a 40-step cap and a 100-step budget, evaluating every 50:
# train 40 (40), train 40 (80), eval 40 at 80, train cut at 20 (100), eval 40 at 100.
EXPECTED = [
    # (episode, eval, stage, steps, termination, total_steps, seed)
    (0, False, 1, 40, Termination.STEP_CAP, 40, 3),
    (1, False, 1, 40, Termination.STEP_CAP, 80, 4),
    (2, True, 2, 40, Termination.STEP_CAP, 80, 3 + EVAL_SEED_OFFSET),
    (3, False, 2, 20, Termination.BUDGET, 100, 5),
    (4, True, 2, 40, Termination.STEP_CAP, 100, 4 + EVAL_SEED_OFFSET),
]


def rows(records):
    return [(r.episode, r.evaluation, r.stage, r.steps, r.termination, r.total_steps, r.seed)
            for r in records]


def test_core_cuts_the_episode_that_reaches_the_budget(tmp_path):
    core = TrainerCore(budget_config(), LAP_M, tmp_path / 'run')
    episodes = run_core(core)
    core.close()
    assert rows(r for r, _ in episodes) == EXPECTED
    assert core.finished and core.next_plan() is None
    record, decisions = episodes[3]
    assert len(decisions) == 21  # states 0..20: exactly the 20 steps left
    assert [d.done for d in decisions] == [False] * 20 + [True]
    assert decisions[-1].truncated and decisions[-1].record is record
    assert not any(d.truncated for d in decisions[:-1])
    # A cut is no terminal state: the last step keeps its shaped reward.
    assert decisions[-1].reward == pytest.approx(STEP_REWARD)
    assert record.episode_return == pytest.approx(20 * STEP_REWARD)
    assert episodes[0][0].episode_return == pytest.approx(40 * STEP_REWARD)
    # metrics.csv holds the same counts.
    assert rows(read_records(tmp_path / 'run' / 'metrics.csv')) == EXPECTED


def test_budget_step_is_no_terminal_even_when_every_terminal_is_penalised():
    config = budget_config(reward=RewardConfig(terminal='all'))
    core = TrainerCore(config, LAP_M)
    episodes = run_core(core)
    cut = episodes[3][1][-1]
    assert episodes[3][0].termination is Termination.BUDGET
    assert cut.reward == pytest.approx(STEP_REWARD) and cut.truncated


def test_summary_carries_the_step_limit():
    import json

    core = TrainerCore(budget_config(), LAP_M)
    summaries = []
    run_core(core, on_record=lambda record: summaries.append(json.loads(core.summary(record))))
    # Training episodes get the budget left at their start, evaluations none.
    assert [s['step_limit'] for s in summaries] == [100, 60, None, 20, None]
    assert [s['total_steps'] for s in summaries] == [40, 80, 80, 100, 100]
    assert [s['finished'] for s in summaries] == [False] * 4 + [True]


def test_resume_keeps_train_steps(tmp_path):
    whole = TrainerCore(budget_config(), LAP_M)
    expected = [r for r, _ in run_core(whole)]

    run = tmp_path / 'run'
    first = TrainerCore(budget_config(), LAP_M, run)
    run_core(first, episodes=2)
    assert first.checkpoint_due  # 2 episodes, checkpoint_every 2
    first.save_state()
    run_core(first, episodes=1)  # one more row that the resume drops (no state saved)
    first.close()

    again = TrainerCore.resume(budget_config(), LAP_M, run)
    assert again.curriculum.state.train_steps == 80
    assert again.curriculum.steps_left == 20
    assert [r.episode for r in read_records(run / 'metrics.csv')] == [0, 1]
    rest = [r for r, _ in run_core(again)]
    again.close()
    assert rows(rest) == rows(expected[2:]) == EXPECTED[2:]
    assert rows(read_records(run / 'metrics.csv')) == EXPECTED
    # and the resumed episodes are the same ones, field for field (but wall time)
    for a, b in zip(rest, expected[2:], strict=True):
        assert {**a.as_row(), 'wall_time_s': 0} == {**b.as_row(), 'wall_time_s': 0}


def test_a_resumed_runs_wall_time_goes_on_from_its_last_kept_row(tmp_path):
    run = tmp_path / 'run'
    first = TrainerCore(budget_config(), LAP_M, run)
    run_core(first, episodes=2)
    first.save_state()
    first.close()
    kept = read_records(run / 'metrics.csv')
    (run / 'metrics.csv').unlink()
    writer = MetricsWriter(run / 'metrics.csv')  # as if the run had trained for an hour
    for record in (kept[0], dataclasses.replace(kept[1], wall_time_s=3600.0)):
        writer.write(record)
    writer.close()
    again = TrainerCore.resume(budget_config(), LAP_M, run)
    rest = [r for r, _ in run_core(again)]
    again.close()
    assert 3600.0 < rest[0].wall_time_s < 3600.0 + 60.0


def test_resume_may_extend_the_budget(tmp_path):
    run = tmp_path / 'run'
    core = TrainerCore(budget_config(), LAP_M, run)
    run_core(core)
    core.save_state()
    core.close()
    cur = CurriculumConfig(total_steps=130, eval_every_steps=50, switch_step=60, base_seed=3)
    config = TrainerConfig(agent='curla', curriculum=cur, rules=EpisodeRules(max_steps=40),
                           tensorboard=False)
    again = TrainerCore.resume(config, LAP_M, run)
    more = [r for r, _ in run_core(again)]
    again.close()
    assert rows(more) == [(5, False, 2, 30, Termination.BUDGET, 130, 6)]


def test_checkpoints_are_due_in_training_but_never_in_an_eval_schedule():
    train = TrainerCore(budget_config(), LAP_M)
    due = []
    for _ in range(5):
        run_core(train, episodes=1)
        due.append(train.checkpoint_due)
    assert due == [False, True, False, True, True]  # every 2nd, and at the end

    config = TrainerConfig(agent='curla', tensorboard=False, checkpoint_every=1,
                           rules=EpisodeRules(max_steps=10))
    evals = TrainerCore(config, LAP_M, curriculum=EvalSchedule('curla', 2, base_seed=4))
    records = []
    for _ in range(2):
        (record, decisions), = run_core(evals, episodes=1)
        records.append(record)
        assert not evals.checkpoint_due
        assert decisions[-1].truncated  # the step cap, no budget
    assert evals.finished
    assert [(r.episode, r.evaluation, r.seed, r.steps, r.total_steps, r.termination)
            for r in records] == [(0, True, 4, 10, 0, Termination.STEP_CAP), (1, True, 5, 10, 0,
                                                              Termination.STEP_CAP)]


def test_progress_line_shows_steps_or_episodes():
    core = TrainerCore(budget_config(), LAP_M)
    (record, decisions), = run_core(core, episodes=1)
    line = progress_line(record, core.curriculum, len(decisions), 2.0)
    assert line.startswith('episode     0 [train] steps 40/100 stage 1 ')
    assert 'step_cap ' in line and line.endswith('41 steps  20.5 steps/s')
    schedule = EvalSchedule('curla', 3)
    rec = EpisodeRecord.from_row({**record.as_row(), 'episode': 1, 'eval': True})
    assert progress_line(rec, schedule, 41, 1.0).startswith('episode     1 [eval ] eval 2/3 ')


# -- parameters -------------------------------------------------------------------------


def test_trainer_config_maps_the_budget_parameters():
    config = trainer_config({'total_steps': 1000, 'eval_every_steps': 400,
                             'switch_fraction': 0.5, 'max_episode_steps': 60, 'seed': 9,
                             'laps': 1, 'agent': 'onefold', 'track': 'oval'})
    cur = config.curriculum
    assert (cur.total_steps, cur.eval_every_steps, cur.switch_at_step, cur.base_seed) == (
        1000, 400, 500, 9)
    assert (config.rules.max_steps, config.rules.laps_to_finish) == (60, 1.0)
    assert (config.agent, config.track) == ('onefold', 'oval')
    # Missing keys are the defaults.
    assert trainer_config({}).curriculum == CurriculumConfig()
    assert set(TRAINER_PARAMS) >= {'total_steps', 'switch_step', 'switch_fraction',
                                   'eval_every_steps', 'evaluate_episodes'}


def test_evaluation_schedule_only_with_evaluate_episodes():
    assert evaluation_schedule({}, LAP_M) is None
    schedule = evaluation_schedule({'evaluate_episodes': 2, 'traffic': 6, 'seed': 11,
                                    'agent': 'sca'}, LAP_M)
    assert isinstance(schedule, EvalSchedule)
    plans = []
    while (plan := schedule.next_episode()) is not None:
        plans.append((plan.agent, plan.seed, plan.traffic, plan.penalty))
        schedule.report(plan.episode, True, 0.0)
    assert plans == [('sca', 11, 6, False), ('sca', 12, 6, False)]


def test_budget_text():
    from curla_trainer.launch import budget_text

    p = dict(TRAINER_PARAMS)
    assert budget_text({**p, 'total_steps': 200000}) == (
        '200000 steps (switch at step 85714, eval every 10 episodes)')
    assert budget_text({**p, 'total_steps': 1000, 'switch_step': 7, 'eval_every_steps': 300}) \
        == '1000 steps (switch at step 7, eval every 300 steps)'
    assert budget_text(p) == '3500 episodes (switch at 1500, eval every 10 episodes)'


# -- metrics.csv from before total_steps ------------------------------------------------


def test_metrics_without_total_steps_read_as_zero(tmp_path):
    record = EpisodeRecord(
        episode=0, train_episode=0, agent='curla', stage=1, evaluation=False, laps=0.25,
        distance_m=250.0, time_s=25.0, avg_speed_kmh=36.0, collisions=1,
        collisions_per_km=4.0, episode_return=12.5, steps=500, termination='off_lane', seed=1,
        traffic=0, start_s=0.0, wall_time_s=3.5, total_steps=500, contact_steps=3)
    path = tmp_path / 'metrics.csv'
    with MetricsWriter(path) as writer:
        writer.write(record)
    header, row = path.read_text().splitlines()
    # A file from before total_steps (and the later columns): the first 18 columns only.
    assert COLUMNS[18:] == ('total_steps', 'eval_action', 'contact_steps', 'worker')
    assert set(LATER_COLUMNS) == set(COLUMNS[18:])
    old = tmp_path / 'old.csv'
    old.write_text(','.join(header.split(',')[:18]) + '\n' + ','.join(row.split(',')[:18])
                   + '\n')
    back, = read_records(old)
    assert (back.total_steps, back.eval_action, back.contact_steps, back.worker) == (0, '', 0, 0)
    assert {**back.as_row(), 'total_steps': 500, 'contact_steps': 3} == record.as_row()


# -- the evaluation-only schedule -------------------------------------------------------


def test_eval_schedule_plans_seeds_and_finishes():
    schedule = EvalSchedule('curla', episodes=3, traffic=5, base_seed=7, track_length_m=LAP_M)
    assert not schedule.saves_checkpoints and schedule.steps_left is None
    plans = []
    while (plan := schedule.next_episode()) is not None:
        assert schedule.next_episode() == plan  # asking twice gives the same plan
        plans.append(plan)
        schedule.report(plan.episode, plan.evaluation, 0.5, steps=100)
    assert [p.seed for p in plans] == [7, 8, 9]
    assert [p.episode for p in plans] == [0, 1, 2]
    assert all(p.evaluation and p.start_s == 0.0 and p.traffic == 5 and p.stage == 2 and p.penalty
               and p.start_policy is StartPolicy.LAP_START for p in plans)
    assert schedule.finished
    assert (schedule.state.evals_done, schedule.state.train_steps) == (3, 0)
    with pytest.raises(CurriculumError, match='does not match'):
        schedule.report(3, True, 0.0)


def test_eval_schedule_refuses_reports_that_do_not_match():
    schedule = EvalSchedule('sca', episodes=2)
    with pytest.raises(CurriculumError, match='report of episode 1 .* does not match'):
        schedule.report(1, True, 0.0)
    with pytest.raises(CurriculumError, match='does not match'):
        schedule.report(0, False, 0.0)
    assert schedule.state.evals_done == 0  # a refused report counts nothing
    schedule.report(0, True, 0.0)
    assert schedule.next_episode().seed == 1
    with pytest.raises(ConfigError, match='>= 1 episode'):
        EvalSchedule('sca', episodes=0)


@pytest.mark.unit
@pytest.mark.parametrize('rules, termination, truncated', [
    # the fake stream drives 0.0005 laps a step: 0.01 laps at state 20
    (EpisodeRules(laps_to_finish=0.01), Termination.LAPS_DONE, True),
    (EpisodeRules(max_offset_m=0.5), Termination.OFF_LANE, False),
])
def test_three_laps_bootstrap_and_failures_do_not(rules, termination, truncated):
    """A finish is a cut the observation cannot see coming (no lap count in it): bootstrap."""
    cur = CurriculumConfig(train_episodes=1, eval_every=0)
    core = TrainerCore(TrainerConfig(agent='curla', curriculum=cur, rules=rules,
                                     tensorboard=False), LAP_M)
    core.begin(core.next_plan())
    k = 0
    while True:
        status = fake_status(k)
        if termination is Termination.OFF_LANE and k == 5:
            status['d'] = 1.0
        decision = core.on_step(status, k * 50_000_000)
        if decision.done:
            break
        k += 1
    assert decision.record.termination is termination
    assert decision.truncated is truncated
    assert termination.bootstraps is truncated
    assert termination.is_terminal_state  # both end the task (the terminal reward sees it)


def test_end_on_collision_ends_training_with_the_failure_reward_and_evaluation_drives_on():
    import dataclasses

    config = budget_config()
    config = dataclasses.replace(config, rules=dataclasses.replace(
        config.rules, end_on_collision=True, collision_threshold=1.0))
    core = TrainerCore(config, LAP_M)
    plan = core.next_plan()
    core.begin(plan)
    for k in range(3):
        assert not core.on_step(fake_status(k), k * 50_000_000).done
    hit = {**fake_status(3), 'collision_intensity': 5.0}
    decision = core.on_step(hit, 3 * 50_000_000)
    assert decision.done and not decision.truncated
    assert decision.record.termination is Termination.COLLISION
    assert decision.reward == config.reward.terminal_reward  # a failure: -10 by default
    # the trainer's params reach the rule
    assert trainer_config({'end_on_collision': True}).rules.end_on_collision
    assert not trainer_config({}).rules.end_on_collision


def test_a_runs_saved_curriculum_is_read_back_or_none_or_a_clear_error(tmp_path):
    from curla_trainer.trainer import STATE_FILE, saved_curriculum

    assert saved_curriculum(tmp_path) is None
    cur = Curriculum.from_name('onefold', CurriculumConfig(total_steps=1000))
    cur.report(0, False, 0.0, steps=321)
    (tmp_path / STATE_FILE).write_text(cur.to_json())
    again = saved_curriculum(tmp_path)
    state = again.state
    assert (again.agent.name, state.train_steps, state.train_done) == ('onefold', 321, 1)
    (tmp_path / STATE_FILE).write_text('{"version": 1, "agent"')
    with pytest.raises(ConfigError, match=f'{STATE_FILE} is not a trainer state'):
        saved_curriculum(tmp_path)
