"""Several rollout workers: the schedule, the trainer core and the loop serve N at once.

The rules are in `curla_trainer.curriculum`'s docstring; each test below checks one of them
on hand-computed counts. The in-process runs (marked slow) check that one worker is the
sequential loop, bit for bit, and that two workers train exactly the budget.
"""

import dataclasses
import json

import numpy as np
import pytest

from curla_trainer.curriculum import (
    EVAL_SEED_OFFSET,
    Curriculum,
    CurriculumConfig,
    CurriculumError,
    CurriculumState,
)
from curla_trainer.episode import EpisodeRules, Termination
from curla_trainer.errors import ConfigError
from curla_trainer.metrics import read_records
from curla_trainer.trainer import STATE_FILE, TrainerConfig, TrainerCore

LAP_M = 1000.0


def begin(cur, worker):
    """Begin the plan `worker` gets now; the plan."""
    plan = cur.next_episode(worker)
    assert plan is not None, f'worker {worker} got no plan'
    cur.begin(plan)
    return plan


def finish(cur, worker, laps=0.0, steps=0):
    """Report `worker`'s episode in flight; its plan."""
    plan = cur.in_flight[worker]
    cur.report(plan.episode, plan.evaluation, laps, steps, worker=worker)
    return plan


# -- the schedule -------------------------------------------------------------------------


@pytest.mark.unit
def test_episodes_are_numbered_in_order_of_start_and_seeded_by_training_index():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=10, eval_every=0,
                                                       base_seed=40))
    plans = [begin(cur, w) for w in (2, 0, 1)]
    assert [(p.episode, p.train_episode, p.seed, p.worker) for p in plans] == [
        (0, 0, 40, 2), (1, 1, 41, 0), (2, 2, 42, 1)]
    # They end in another order; the next start takes the next number, whoever ends.
    finish(cur, 1)
    finish(cur, 2)
    assert cur.state.episodes_done == 2 and cur.state.train_done == 2
    nxt = begin(cur, 1)
    assert (nxt.episode, nxt.train_episode, nxt.seed, nxt.worker) == (3, 3, 43, 1)
    assert cur.next_episode(0) == plans[1]  # a worker in flight gets its own plan back
    assert set(cur.in_flight) == {0, 1}


@pytest.mark.unit
def test_a_plan_is_fixed_at_begin_and_a_stale_one_is_refused():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=10, eval_every=0))
    stale = cur.next_episode(1)
    assert cur.next_episode(1) == stale  # asking changes nothing
    begin(cur, 0)  # worker 0 takes episode 0 first
    with pytest.raises(CurriculumError, match='not the plan for that worker'):
        cur.begin(stale)
    assert cur.next_episode(1).episode == 1
    with pytest.raises(CurriculumError, match='worker 0 runs episode 0'):
        cur.begin(dataclasses.replace(stale, worker=0, episode=5))
    with pytest.raises(CurriculumError, match='does not match'):
        cur.report(0, False, 0.0, worker=1)  # worker 1 runs nothing; episode 0 is worker 0's
    cur.begin(cur.in_flight[0])  # beginning the same plan again restarts it


@pytest.mark.unit
def test_rounds_run_on_worker_0_while_the_others_train():
    cfg = CurriculumConfig(train_episodes=6, eval_every=2, eval_actions=('mean', 'expected'),
                           base_seed=0)
    cur = Curriculum.from_name('curla', cfg)
    begin(cur, 0)                       # episode 0, training index 0
    begin(cur, 1)                       # episode 1, training index 1
    finish(cur, 1)
    assert not cur.eval_due             # 1 training episode finished
    finish(cur, 0)
    assert cur.eval_due                 # 2 finished, by both workers: a round is owed
    # Worker 1 keeps training; worker 0 takes the round's episodes one after another.
    t = begin(cur, 1)
    assert (t.episode, t.evaluation, t.train_episode) == (2, False, 2)
    e1 = begin(cur, 0)
    assert (e1.episode, e1.evaluation, e1.eval_action, e1.train_episode, e1.seed) == (
        3, True, 'mean', 2, EVAL_SEED_OFFSET)
    finish(cur, 1)                      # training goes on during the round: 3 finished
    t = begin(cur, 1)
    assert (t.episode, t.evaluation, t.train_episode) == (4, False, 3)
    finish(cur, 0, laps=0.2)
    e2 = begin(cur, 0)
    # The round's second pass: same seed, and the counts of the round's start (the agent
    # evaluates the policy snapshot of that moment), not the 3 finished now.
    assert (e2.episode, e2.eval_action, e2.train_episode, e2.seed) == (
        5, 'expected', 2, EVAL_SEED_OFFSET)
    assert cur.round_start == (2, 0)
    finish(cur, 0, laps=0.4)
    assert cur.state.eval_rounds_done == 1 and cur.state.eval_round_laps == [0.4]
    assert cur.round_start == (3, 0)    # no round in progress: the counts now
    # Worker 1 never evaluates, even with a round owed while worker 0 is busy.
    begin(cur, 0)
    finish(cur, 1)
    finish(cur, 0)                      # 5 finished: round 2 owed (4 // 2 = 2 > 1)
    assert cur.eval_due and not cur.next_episode(1).evaluation
    assert cur.next_episode(0).evaluation


@pytest.mark.unit
def test_eval_every_steps_counts_the_finished_steps_of_every_worker():
    cur = Curriculum.from_name('sca', CurriculumConfig(total_steps=1000, eval_every_steps=100))
    begin(cur, 0)
    begin(cur, 1)
    finish(cur, 1, steps=60)
    assert not cur.eval_due
    finish(cur, 0, steps=50)            # 110 finished steps over both workers
    assert cur.eval_due and cur.next_episode(0).evaluation
    assert not cur.next_episode(1).evaluation


def feed(cur, worker, states):
    """Feed `states` training states of `worker`'s episode (laps 0)."""
    for _ in range(states):
        cur.observe_laps(0.0, worker)


@pytest.mark.unit
def test_the_budget_is_shared_and_promised_steps_count():
    cur = Curriculum.from_name('sca', CurriculumConfig(total_steps=10, eval_every=0))
    begin(cur, 0)
    begin(cur, 1)
    assert cur.steps_left_for(0) == cur.steps_left_for(1) == 10 and cur.steps_left == 10
    feed(cur, 0, 3)                     # worker 0 answered states 0..2: 3 steps promised
    feed(cur, 1, 1)
    assert (cur.steps_left_for(0), cur.steps_left_for(1), cur.steps_left) == (9, 7, 6)
    finish(cur, 1, steps=0)             # ended at its state 0: it promised nothing real
    assert (cur.steps_left_for(0), cur.steps_left) == (10, 7)
    begin(cur, 1)
    feed(cur, 1, 7)
    assert cur.steps_left == 0 and cur.next_episode(2) is None  # all promised: no plan
    assert cur.steps_left_for(0) == 3   # worker 0 is cut at its state 3
    finish(cur, 0, steps=3)
    assert cur.next_episode(0) is None and not cur.finished  # worker 1 still in flight
    finish(cur, 1, steps=7)
    assert cur.state.train_steps == 10 and cur.finished


@pytest.mark.unit
def test_an_owed_round_finishes_on_worker_0_while_the_others_get_nothing():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=2, eval_every=2))
    begin(cur, 0)
    begin(cur, 1)
    assert cur.next_episode(2) is None  # both training episodes started: no third
    finish(cur, 0)
    assert cur.next_episode(0) is None  # the round is owed only once both have finished
    finish(cur, 1)
    assert cur.training_done and not cur.finished
    assert cur.next_episode(1) is None and cur.next_episode(0).evaluation
    begin(cur, 0)
    assert not cur.finished             # the evaluation is in flight
    finish(cur, 0)
    assert cur.finished and cur.next_episode(0) is None


@pytest.mark.unit
def test_one_checkpoint_is_moved_by_every_worker_and_each_episode_keeps_its_start():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=10, eval_every=0),
                               track_length_m=LAP_M)
    a = begin(cur, 0)
    b = begin(cur, 1)
    assert a.start_s == b.start_s == 0.0
    cur.observe_laps(0.12, 0)           # worker 0 at 120 m: checkpoint 100
    c = begin(cur, 2)
    assert c.start_s == 100.0
    cur.observe_laps(0.07, 1)           # worker 1 from 0 reached 70 m: nothing further
    assert cur.state.checkpoint_s == 100.0
    cur.observe_laps(0.08, 2)           # worker 2 from 100 reached 180 m: 150
    assert cur.state.checkpoint_s == 150.0
    cur.observe_laps(0.21, 1)           # worker 1 from its own start 0 at 210 m: 200
    assert cur.state.checkpoint_s == 200.0
    assert cur.in_flight[2].start_s == 100.0  # its plan keeps the start it began at


@pytest.mark.unit
def test_a_fixed_switch_applies_to_plans_started_after_it():
    cur = Curriculum.from_name('curla', CurriculumConfig(train_episodes=10, switch_episode=2,
                                                         eval_every=0, traffic=5))
    a, b = begin(cur, 0), begin(cur, 1)
    finish(cur, 0)
    c = begin(cur, 0)                   # training index 2, but 1 finished: still stage 1
    finish(cur, 1)                      # 2 finished: the switch
    d = begin(cur, 1)
    assert [(p.stage, p.traffic, p.penalty) for p in (a, b, c, d)] == [
        (1, 0, False)] * 3 + [(2, 5, True)]
    assert cur.state.switched_at == 2
    assert cur.in_flight[0] == c        # the episode in flight keeps its stage


@pytest.mark.unit
def test_a_step_switch_counts_finished_steps_of_all_workers():
    cur = Curriculum.from_name('curla', CurriculumConfig(total_steps=100, switch_step=30,
                                                         eval_every=0))
    begin(cur, 0)
    begin(cur, 1)
    feed(cur, 0, 40)                    # 40 steps in flight do not switch
    finish(cur, 1, steps=20)
    assert cur.next_episode(1).stage == 1
    finish(cur, 0, steps=40)            # 60 finished
    assert cur.next_episode(1).stage == 2 and cur.state.switched_at == 2


@pytest.mark.unit
def test_a_gated_switch_applies_after_the_round_and_not_to_episodes_in_flight():
    cfg = CurriculumConfig(train_episodes=20, switch_episode=19, eval_every=1,
                           switch_mode='gated', gate_laps=0.5, gate_window=1,
                           gate_min_episode=1)
    cur = Curriculum.from_name('curla', cfg)
    begin(cur, 0)
    finish(cur, 0)
    begin(cur, 0)                       # the round's evaluation
    t = begin(cur, 1)
    finish(cur, 0, laps=0.9)            # the gate opens
    assert cur.stage == 2 and cur.in_flight[1] == t and t.stage == 1
    assert cur.next_episode(0).stage == 2


# -- resume ------------------------------------------------------------------------------


OLD_STATE_KEYS = {'episodes_done', 'train_done', 'evals_done', 'eval_rounds_done',
                  'round_laps', 'eval_round_laps', 'switched_at', 'checkpoint_s',
                  'train_steps'}


@pytest.mark.unit
def test_one_worker_writes_the_state_file_of_before_the_workers():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=5, eval_every=2))
    for _ in range(4):
        begin(cur, 0)
        finish(cur, 0, steps=3)
    begin(cur, 0)                       # even mid-episode (its number is given again)
    assert set(cur.to_dict()['state']) == OLD_STATE_KEYS
    again = Curriculum.from_json(cur.to_json())
    assert again.next_episode(0) == cur.in_flight[0]
    # ... and a state file of before the new fields reads with the same counters
    state = CurriculumState(**{k: v for k, v in cur.to_dict()['state'].items()})
    assert (state.episodes_started, state.train_started) == (4, 3)


@pytest.mark.unit
def test_episodes_in_flight_at_a_save_are_lost_leaving_gaps_only_below_finished_ones():
    cur = Curriculum.from_name('sca', CurriculumConfig(train_episodes=20, eval_every=0,
                                                       base_seed=100))
    for w in range(3):
        begin(cur, w)                   # episodes 0, 1, 2 (training indices 0, 1, 2)
    finish(cur, 1)
    begin(cur, 1)                       # episode 3
    finish(cur, 2)
    # In flight: 0 (worker 0, below the finished 1 and 2) and 3 (worker 1, the last started)
    saved = cur.saved_state()
    assert (saved.episodes_started, saved.train_started, saved.lost_episodes) == (3, 3, [0])
    data = cur.to_dict()['state']
    assert (data['episodes_started'], data['lost_episodes']) == (3, [0])
    again = Curriculum.from_json(cur.to_json())
    fresh = begin(again, 1)
    assert (fresh.episode, fresh.train_episode, fresh.seed) == (3, 3, 103)
    assert again.state.train_done == 2  # the lost ones count nothing
    # the live curriculum is unchanged by saving
    assert cur.state.episodes_started == 4 and set(cur.in_flight) == {0, 1}


def fake_status(k, laps_per_step=0.0005):
    return {'alpha': 0.0, 'd': 0.0, 'speed_kmh': 36.0, 'collision_intensity': 0.0,
            'laps': laps_per_step * k}


class FakeLoops:
    """Round-robin lockstep loops of fake states driving a TrainerCore (no sim, no agent)."""

    def __init__(self, core):
        self.core = core
        self.k = {}

    def start(self, worker):
        plan = self.core.next_plan(worker)
        if plan is not None:
            self.core.begin(plan)
            self.k[worker] = 0
        return plan

    def step(self, worker):
        k = self.k[worker]
        decision = self.core.on_step(fake_status(k), (1000 + k) * 50_000_000, worker=worker)
        self.k[worker] = k + 1
        if decision.done:
            del self.k[worker]
        return decision

    def run(self, order=None):
        """Step every worker in turn (or in `order`, cycled) until the run is finished."""
        records = []
        n = self.core.workers
        order = order or list(range(n))
        i = 0
        while not self.core.finished:
            w = order[i % len(order)]
            i += 1
            if w not in self.k and self.start(w) is None:
                if i > 10_000:
                    raise AssertionError('no worker can run')
                continue
            decision = self.step(w)
            if decision.record is not None:
                records.append(decision.record)
        return records


def core_config(workers, **cur):
    cur = CurriculumConfig(**{'base_seed': 3, **cur})
    return TrainerConfig(agent='curla', curriculum=cur, rules=EpisodeRules(max_steps=40),
                         tensorboard=False, checkpoint_every=2, workers=workers)


@pytest.mark.unit
def test_core_cuts_at_the_shared_budget_exactly():
    # Budget 100, step cap 40, two workers in lockstep: 40 + 40, then both are cut at
    # 10 (20 steps left, 10 promised by each).
    core = TrainerCore(core_config(2, total_steps=100, eval_every=0), LAP_M)
    records = FakeLoops(core).run()
    assert [(r.worker, r.steps, r.termination) for r in records] == [
        (0, 40, Termination.STEP_CAP), (1, 40, Termination.STEP_CAP),
        (0, 10, Termination.BUDGET), (1, 10, Termination.BUDGET)]
    assert sum(r.steps for r in records) == 100 == core.curriculum.state.train_steps
    assert [r.total_steps for r in records] == [40, 80, 90, 100]


@pytest.mark.unit
@pytest.mark.parametrize('workers, order', [(2, [0, 0, 1]), (3, [2, 0, 1, 1, 2, 2])])
def test_core_trains_exactly_the_budget_whatever_the_interleaving(workers, order):
    core = TrainerCore(core_config(workers, total_steps=157, eval_every_steps=50), LAP_M)
    records = FakeLoops(core).run(order)
    train = [r for r in records if not r.evaluation]
    assert sum(r.steps for r in train) == 157 == core.curriculum.state.train_steps
    assert {r.worker for r in records if r.evaluation} == {0}
    assert {r.worker for r in train} == set(range(workers))
    # episode numbers: every one started is reported once (none lost without a resume)
    assert sorted(r.episode for r in records) == list(range(len(records)))
    assert sorted(r.seed - 3 for r in train) == list(range(len(train)))
    assert core.curriculum.state.eval_rounds_done == 157 // 50


@pytest.mark.unit
def test_core_refuses_a_worker_it_does_not_run_and_steps_outside_an_episode():
    core = TrainerCore(core_config(2, train_episodes=3, eval_every=0), LAP_M)
    with pytest.raises(ConfigError, match='valid: 0 to 1'):
        core.next_plan(2)
    with pytest.raises(ConfigError, match='outside an episode of worker 1'):
        core.on_step(fake_status(0), 0, worker=1)
    with pytest.raises(ConfigError, match='workers must be an integer >= 1'):
        core_config(0)


@pytest.mark.unit
def test_a_record_summary_and_abort_are_per_worker():
    core = TrainerCore(core_config(2, total_steps=60, eval_every=0), LAP_M)
    loops = FakeLoops(core)
    loops.start(0)
    loops.start(1)
    for _ in range(5):
        loops.step(0)
        loops.step(1)
    record = core.abort(worker=1)
    assert (record.worker, record.steps, record.termination) == (1, 4, Termination.ABORTED)
    summary = json.loads(core.summary(record))
    assert summary['worker'] == 1 and summary['step_limit'] == 55  # 60 less worker 0's 5
    assert core.plan_of(1) is None and core.plan_of(0).episode == 0
    assert core.abort(worker=1) is None


@pytest.mark.unit
def test_a_lost_workers_episode_ends_even_without_a_state_and_the_others_train_the_budget():
    # A remote worker lost between its reset and its first state: its begun episode must
    # end in a row (no hole in the numbers), and the run must finish on worker 0 alone.
    core = TrainerCore(core_config(2, total_steps=100, eval_every=0), LAP_M)
    loops = FakeLoops(core)
    loops.start(0)
    loops.start(1)
    for _ in range(5):
        loops.step(0)
    assert core.abort(worker=1) is None              # no state: it would stay begun
    lost = core.abort(worker=1, empty=True)
    del loops.k[1]
    assert (lost.episode, lost.worker, lost.steps, lost.termination) == (
        1, 1, 0, Termination.ABORTED)
    records = [lost] + loops.run(order=[0])
    assert core.finished
    assert sorted(r.episode for r in records) == list(range(len(records)))
    assert sum(r.steps for r in records) == 100 == core.curriculum.state.train_steps
    assert {r.worker for r in records[1:]} == {0}


@pytest.mark.unit
def test_checkpoints_count_the_finished_episodes_of_every_worker(tmp_path):
    core = TrainerCore(core_config(2, total_steps=200, eval_every=0), LAP_M, tmp_path)
    loops = FakeLoops(core)
    due = []
    loops.start(0)
    loops.start(1)
    while not core.finished:
        for w in (0, 1):
            if w not in loops.k and loops.start(w) is None:
                continue
            if loops.step(w).record is not None:
                due.append(core.checkpoint_due)
    core.close()
    assert due == [False, True, False, True, False, True]  # every 2nd of all, and the end


@pytest.mark.unit
def test_resume_drops_the_rows_of_lost_episodes_and_goes_on(tmp_path):
    run = tmp_path / 'run'
    config = core_config(2, total_steps=200, eval_every=0)
    core = TrainerCore(config, LAP_M, run)
    loops = FakeLoops(core)
    loops.start(0)
    for _ in range(10):
        loops.step(0)                   # worker 0: episode 0 at state 10
    loops.start(1)
    while loops.step(1).record is None:  # worker 1: episode 1 to its 40-step cap
        pass
    assert core.checkpoint_due is False
    core.save_state()                   # episode 0 is in flight: lost, below episode 1
    while loops.step(0).record is None:  # it ends after the save: its row is written
        pass
    core.close()
    assert [r.episode for r in read_records(run / 'metrics.csv')] == [1, 0]
    state = json.loads((run / STATE_FILE).read_text())['state']
    assert (state['episodes_started'], state['lost_episodes'], state['train_started']) == (
        2, [0], 2)
    again = TrainerCore.resume(config, LAP_M, run)
    assert [r.episode for r in read_records(run / 'metrics.csv')] == [1]
    records = FakeLoops(again).run()
    again.close()
    rows = read_records(run / 'metrics.csv')
    assert [r.episode for r in rows] == [1] + [r.episode for r in records]
    assert records[0].episode == 2 and records[0].seed == 3 + 2  # index 0's seed is skipped
    assert sum(r.steps for r in rows) == 200


# -- the agent's snapshot for a round ----------------------------------------------------


@pytest.mark.unit
def test_an_evaluating_worker_takes_a_new_snapshot_only_when_asked():
    from curla_agent.online import AgentMode, OnlineAgent
    from curla_agent.ppo import PPOConfig

    tiny = PPOConfig(z_dim=4, n_measurements=3, pi_hidden=(8,), vf_hidden=(8,), horizon=3,
                     batch_size=3, epochs=1, lr=1e-2)
    a = OnlineAgent(tiny, workers=2)
    lat, meas = np.arange(4, dtype=np.float32) / 4, np.array([0.1, 0.5, 20.0], np.float32)

    def evaluation_episode(**mode):
        """Worker 1's first action of a one-step evaluation episode."""
        a.set_mode(AgentMode.EVAL, worker=1, **mode)
        action = a.on_step(lat, meas, 0.0, False, 0, worker=1).action
        a.on_step(lat, meas, 0.0, True, 1, worker=1)
        return action

    first = evaluation_episode()
    for step in range(5):               # worker 0 alone learns: an update at its 3rd step
        a.on_step(lat, meas, 1.0, False, step, worker=0)
    assert a.learner.n_updates == 1
    live = a.learner.act(np.concatenate([lat, meas * a._scale]), deterministic=True).action
    assert not np.array_equal(live, first)
    # the round's next episode: still the round's snapshot; a new round: the policy now
    np.testing.assert_array_equal(evaluation_episode(), first)
    np.testing.assert_array_equal(evaluation_episode(new_snapshot=True), live)


# -- the in-process loop -------------------------------------------------------------------


class FakeWorld:
    """A lockstep world whose ego drives at 36 km/h and leaves its lane by the seed's step.

    Episodes of different lengths; it records the controls it gets.
    """

    def __init__(self):
        from curla_sim.types import StepResult, VehicleStatus

        self._result, self._status = StepResult, VehicleStatus
        self.episode = -1
        self.t_ns = 0
        self.controls = []

    def _res(self):
        off = self.k >= 6 + self.seed % 7
        status = self._status(steer=0.0, throttle=0.5, speed_mps=10.0, d=4.0 if off else 0.0,
                              alpha=0.0, progress=0.0, laps=0.0005 * self.k,
                              collision_intensity=0.0, collision_other=0, x=0.0, y=0.0, yaw=0.0)
        return self._result(self.k, self.t_ns, np.zeros((2, 2, 3), np.uint8), status)

    def reset(self, config):
        self.episode += 1
        self.seed, self.k = config.seed, 0
        self.t_ns += 1_000_000_000
        return self._res()

    def step(self, control):
        self.controls.append(control)
        self.k += 1
        self.t_ns += 50_000_000
        return self._res()


def fake_loop(workers, horizon=5, **cur):
    from curla_agent.online import OnlineAgent
    from curla_agent.ppo import PPOConfig
    from curla_trainer.inprocess import WorkerLoop

    tiny = PPOConfig(z_dim=4, n_measurements=3, pi_hidden=(8,), vf_hidden=(8,),
                     horizon=horizon, batch_size=5, epochs=1)
    agent = OnlineAgent(tiny, workers=workers)
    core = TrainerCore(core_config(workers, **cur), LAP_M)
    worlds = [FakeWorld() for _ in range(workers)]
    return WorkerLoop(worlds, lambda image: np.full(4, 0.5, np.float32), agent, core)


@pytest.mark.unit
@pytest.mark.parametrize('workers', [2, 3])
def test_the_loop_steps_every_worker_and_trains_the_budget_exactly(workers):
    loop = fake_loop(workers, total_steps=101, eval_every_steps=30,
                     eval_actions=('mean', 'expected'))
    records = []
    states = loop.run(lambda record, n, wall: records.append((record, n)))
    assert loop.core.finished
    train = [r for r, _ in records if not r.evaluation]
    assert sum(r.steps for r in train) == 101
    assert {r.worker for r in train} == set(range(workers))
    assert {r.worker for r, _ in records if r.evaluation} == {0}
    assert states == sum(n for _, n in records) == sum(r.steps + 1 for r, _ in records)
    # every transition of a world came from an action the agent gave for that world
    assert [len(s.world.controls) for s in loop.slots] == [
        sum(r.steps for r, _ in records if r.worker == k) for k in range(workers)]
    agent = loop.agent
    assert agent.learner.n_updates >= 101 // (5 * workers) - 1
    assert not any(wk.held is not None for wk in agent.workers)


@pytest.mark.unit
def test_a_held_worker_waits_and_idle_workers_do_not_hold_the_others():
    # 3 workers, horizon 4, budget 59: worker 0 is held (its stream full) when workers 1
    # and 2 are cut at the budget with their streams short of full. No step is left, so
    # they get no plan and their streams never fill: the loop updates without them, and
    # worker 0 takes its last step (its episode ends at the budget's point, off-lane).
    loop = fake_loop(3, horizon=4, total_steps=59, eval_every=0)
    released = []
    release = loop.agent.release_stalled

    def spy(*args, **kwargs):
        released.append(release(*args, **kwargs))
        return released[-1]

    loop.agent.release_stalled = spy
    records = []
    loop.run(lambda record, n, wall: records.append(record))
    loop.agent.release_stalled = release
    assert loop.core.finished
    assert [(r.worker, r.steps, r.termination.value) for r in records] == [
        (0, 9, 'off_lane'), (1, 10, 'off_lane'), (2, 11, 'off_lane'), (1, 6, 'off_lane'),
        (2, 7, 'off_lane'), (1, 3, 'budget'), (2, 1, 'budget'), (0, 12, 'off_lane')]
    assert sum(r.steps for r in records) == 59
    assert len(released) == 1 and [k for k, _ in released[0].released] == [0]
    assert released[0].metrics is not None  # one update over the partial streams


@pytest.mark.unit
def test_max_states_aborts_the_episodes_running_then():
    loop = fake_loop(2, total_steps=1000, eval_every=0)
    records = []
    assert loop.run(lambda record, n, wall: records.append(record), max_states=15) == 15
    assert records[-1].termination is Termination.ABORTED
    assert all(s.plan is None for s in loop.slots)


@pytest.mark.unit
def test_the_loop_needs_a_world_per_worker_and_an_agent_for_as_many():
    from curla_agent.online import OnlineAgent
    from curla_agent.ppo import PPOConfig
    from curla_trainer.inprocess import WorkerLoop

    core = TrainerCore(core_config(2, train_episodes=1, eval_every=0), LAP_M)
    with pytest.raises(ConfigError, match='1 worlds for a trainer of 2 workers'):
        WorkerLoop([FakeWorld()], None, OnlineAgent(PPOConfig(), workers=2), core)
    with pytest.raises(ConfigError, match='the agent acts for 1 workers'):
        WorkerLoop([FakeWorld(), FakeWorld()], None, OnlineAgent(PPOConfig()), core)


def sequential_train(params, run_dir):
    """The in-process training of before the workers: `run_episode` after `run_episode`.

    Checkpoints as `train` writes them.
    """
    from curla_trainer.inprocess import (
        BEST_NAME,
        CHECKPOINT_NAME,
        BestEval,
        build_loop,
        run_episode,
    )

    checkpoint = run_dir / 'checkpoints' / CHECKPOINT_NAME
    best = BestEval.load(run_dir / 'checkpoints' / BEST_NAME)
    loop = build_loop(params, run_dir)
    try:
        while not loop.core.finished:
            record, _ = run_episode(loop.world, loop.encoder, loop.agent, loop.core)
            if record is None:
                break
            if record.evaluation and best.improves(record):
                loop.agent.save(best.path.with_suffix('.pt'))
                best.save(record)
            if loop.core.checkpoint_due:
                loop.agent.save(checkpoint)
                loop.core.save_state()
    finally:
        loop.close()


SHORT = {'total_steps': 400, 'max_episode_steps': 90, 'eval_every_steps': 150, 'seed': 7,
         'traffic': 2, 'checkpoint_every': 3, 'track': 'oval', 'switch_fraction': 0.4}


def short_params(run_dir, resume=False, **overrides):
    from curla_trainer import launch

    params = launch.resolve(launch.load_yaml(launch.DEFAULT_PARAMS), None,
                            {**SHORT, **overrides}, run_dir=run_dir, bag_dir=None,
                            resume=resume)
    launch.node_params(params, 'curla_trainer')['eval_actions'] = ['mean', 'expected']
    return params


def rows_without_wall_time(run_dir):
    return [{**r.as_row(), 'wall_time_s': 0.0} for r in read_records(run_dir / 'metrics.csv')]


def same_checkpoint(a, b) -> bool:
    import torch

    def same(x, y):
        if isinstance(x, dict):
            return x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
        if isinstance(x, list | tuple):
            return len(x) == len(y) and all(same(i, j) for i, j in zip(x, y, strict=True))
        if torch.is_tensor(x):
            return torch.equal(x, y)
        return x == y

    return same(torch.load(a, weights_only=False), torch.load(b, weights_only=False))


@pytest.mark.slow
def test_one_worker_is_the_sequential_loop_bit_for_bit(tmp_path):
    from curla_trainer.inprocess import train

    old, new = tmp_path / 'sequential', tmp_path / 'workers'
    sequential_train(short_params(old), old)
    assert train(short_params(new), new, echo=lambda line: None) == 0
    rows = rows_without_wall_time(new)
    assert rows == rows_without_wall_time(old)
    assert {r['worker'] for r in rows} == {0}
    assert {r['eval'] for r in rows} == {True, False}  # both kinds, and the budget's cut:
    assert rows[-1]['termination'] == 'budget' and rows[-1]['total_steps'] == 400
    assert (new / STATE_FILE).read_text() == (old / STATE_FILE).read_text()
    for name in ('agent.pt', 'best.pt'):
        assert same_checkpoint(new / 'checkpoints' / name, old / 'checkpoints' / name), name


@pytest.mark.slow
def test_two_workers_in_process_train_exactly_the_budget(tmp_path):
    from curla_trainer.inprocess import train

    run = tmp_path / 'run'
    lines = []
    assert train(short_params(run, workers=2), run, echo=lines.append) == 0
    rows = read_records(run / 'metrics.csv')
    train_rows = [r for r in rows if not r.evaluation]
    assert {r.worker for r in train_rows} == {0, 1}
    assert {r.worker for r in rows if r.evaluation} == {0}
    assert sum(r.steps for r in train_rows) == 400
    assert max(r.total_steps for r in rows) == 400
    assert sorted(r.episode for r in rows) == list(range(len(rows)))
    assert any('[train w1]' in line for line in lines) and lines[-1] == 'run finished'
    state = json.loads((run / STATE_FILE).read_text())['state']
    assert state['train_steps'] == 400 and state['episodes_done'] == len(rows)


@pytest.mark.unit
@pytest.mark.parametrize('argv, message', [
    (['--workers', '0'], '--workers must be >= 1'),
    (['--workers', '0', '--in-process'], '--workers must be >= 1'),
])
def test_curla_train_refuses_fewer_than_one_worker(tmp_path, capsys, argv, message):
    from curla_trainer.cli import main

    code = main(['train', '--run', 'x', '--runs-dir', str(tmp_path)] + argv)
    assert code == 1 and message in capsys.readouterr().err
    assert not (tmp_path / 'x').exists()  # refused before anything was written


@pytest.mark.unit
def test_with_a_bag_the_recorder_records_every_worker(tmp_path):
    from curla_trainer.launch import DEFAULT_PARAMS, graph_processes, load_yaml, resolve

    def resolved(workers, base=None):
        return resolve(base or load_yaml(DEFAULT_PARAMS), None, {'workers': workers},
                       tmp_path / 'run', tmp_path / 'bag', False)

    two = resolved(2)
    assert two['curla_recorder']['ros__parameters']['workers'] == 2
    assert two['curla_agent']['ros__parameters']['workers'] == 2
    assert [label for label, _ in graph_processes(two)][:2] == ['curla_recorder',
                                                                'curla_sim.w0']
    # one worker: the recorder's section as before (its own default), unless the file
    # sets it (a resumed run of several workers keeps them)
    one = resolved(None)
    assert 'workers' not in one['curla_recorder']['ros__parameters']
    assert resolved(None, base=two)['curla_recorder']['ros__parameters']['workers'] == 2


@pytest.mark.slow
def test_a_run_stopped_and_resumed_is_the_uninterrupted_run_bit_for_bit(tmp_path):
    """The checkpoint keeps the unfinished rollout, so a resume changes nothing.

    The run stops (as at Ctrl-C) while episode 4 ends, after the checkpoint of episodes
    0-2; the resume redoes episodes 3-4 from there. Before the rollout was kept, the
    resumed run trained on without the transitions since the last update and drifted off.
    """
    from curla_trainer.inprocess import train

    whole, cut = tmp_path / 'whole', tmp_path / 'cut'
    assert train(short_params(whole), whole, echo=lambda line: None) == 0

    def stop_at_episode_4(line):
        if line.startswith('episode     4 '):
            raise KeyboardInterrupt

    assert train(short_params(cut), cut, echo=stop_at_episode_4) == 130
    stopped = rows_without_wall_time(cut)
    assert [r['episode'] for r in stopped] == [0, 1, 2, 3, 4]  # 3 and 4 past the checkpoint
    assert train(short_params(cut, resume=True), cut, resume=True,
                 echo=lambda line: None) == 0
    assert rows_without_wall_time(cut) == rows_without_wall_time(whole)
    assert (cut / STATE_FILE).read_text() == (whole / STATE_FILE).read_text()
    for name in ('agent.pt', 'best.pt'):
        assert same_checkpoint(cut / 'checkpoints' / name, whole / 'checkpoints' / name), name


@pytest.mark.unit
def test_best_eval_prefers_the_faster_of_two_3_lap_finishes(tmp_path):
    # A 3-lap finish ends at the first state past the cap, so laps differ by a step's
    # distance: 3.0006 laps at 55 km/h must not beat 3.0000 at 60.
    from types import SimpleNamespace

    from curla_trainer.inprocess import BestEval

    def record(laps, kmh):
        return SimpleNamespace(laps=laps, avg_speed_kmh=kmh)

    best = BestEval(tmp_path / 'best.json')
    best.laps, best.speed = 3.0, 60.4
    assert not best.improves(record(3.0006, 55.2))
    assert best.improves(record(2.9999, 61.0))
    best.laps, best.speed = 1.28, 55.0
    assert best.improves(record(1.30, 40.0)) and not best.improves(record(1.285, 50.0))
