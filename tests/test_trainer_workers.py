"""The trainer node's per-worker bookkeeping (curla_trainer.ros.trainer_workers), no ROS."""

import pytest

from curla_trainer.curriculum import Curriculum, CurriculumConfig
from curla_trainer.ros.trainer_workers import (
    PROBE_EVERY_S,
    RECORDER_NODE,
    Checkpoints,
    Notice,
    Phase,
    Slot,
    Watch,
    agent_parameters,
    idle_workers,
    missing_end,
    probe_due,
    recorder_readers,
    sim_parameters,
    waiting_line,
    watch,
    without_episode,
    worker_names,
)

pytestmark = pytest.mark.unit


def test_one_worker_keeps_todays_names_and_several_go_under_their_namespace():
    one = worker_names(0, 1)
    assert (one.namespace, one.status, one.reward, one.reset, one.sim_node) == (
        '', '/vehicle/status', '/trainer/reward', '/sim/reset', 'curla_sim')
    w1 = worker_names(1, 2)
    assert (w1.namespace, w1.status, w1.reward, w1.reset, w1.image, w1.latent, w1.control,
            w1.sim_node) == ('/w1', '/w1/vehicle/status', '/w1/trainer/reward', '/w1/sim/reset',
                             '/w1/camera/image_raw', '/w1/vae/latent', '/w1/vehicle/control',
                             '/w1/curla_sim')
    assert (one.odom, w1.odom) == ('/odom', '/w1/odom')
    assert worker_names(0, 2).sim_node == '/w0/curla_sim'
    assert worker_names(1, 2, sim_node='/elsewhere/sim').sim_node == '/elsewhere/sim'
    with pytest.raises(ValueError):
        worker_names(2, 2)


def test_a_recorder_is_ready_with_its_readers_of_every_workers_topics():
    # one worker: today's topics (the recorder the only reader of /odom and the summaries)
    assert recorder_readers([worker_names(0, 1)]) == [
        ('/trainer/episode', 1), ('/trainer/reward', 2), ('/odom', 1), ('/camera/image_raw', 2)]
    two = recorder_readers([worker_names(k, 2) for k in range(2)])
    assert two[0] == ('/trainer/episode', 1) and len(two) == 7
    assert ('/w1/odom', 1) in two and ('/w0/trainer/reward', 2) in two
    assert ('/w1/camera/image_raw', 2) in two


def test_a_worker_is_not_ready_while_only_the_recorder_reads_its_lockstep_topics():
    w1 = worker_names(1, 2)
    chain = {('/w1/camera/image_raw', 'subscribers'): ['curla_encoder'],
             ('/w1/vae/latent', 'publishers'): ['curla_encoder'],
             ('/w1/vae/latent', 'subscribers'): ['curla_agent'],
             ('/w1/vehicle/status', 'subscribers'): ['curla_trainer', 'curla_agent'],
             ('/w1/vehicle/control', 'subscribers'): ['curla_sim'],
             ('/w1/vehicle/control', 'publishers'): ['curla_agent'],
             ('/w1/trainer/reward', 'subscribers'): ['curla_agent']}
    assert missing_end(w1, lambda topic, kind: chain[topic, kind]) is None
    # the recorder reads every one of them, the agent not yet: not ready
    recorder_only = {key: ([RECORDER_NODE] + [n for n in nodes if n != 'curla_agent'])
                     for key, nodes in chain.items()}
    assert missing_end(w1, lambda topic, kind: recorder_only[topic, kind]) == (
        'subscribers of /w1/vae/latent')
    no_encoder = {**chain, ('/w1/camera/image_raw', 'subscribers'): [RECORDER_NODE]}
    assert missing_end(w1, lambda topic, kind: no_encoder[topic, kind]) == (
        'subscribers of /w1/camera/image_raw')
    # the status needs both the trainer and the agent
    one_status = {**chain, ('/w1/vehicle/status', 'subscribers'): ['curla_trainer',
                                                                   RECORDER_NODE]}
    assert missing_end(w1, lambda topic, kind: one_status[topic, kind]) == (
        'subscribers of /w1/vehicle/status')


def _curriculum(eval_episodes=2):
    cur = Curriculum.from_name('curla', CurriculumConfig(
        train_episodes=4, switch_episode=2, eval_every=1, eval_episodes=eval_episodes),
        track_length_m=1000.0)
    return cur


def test_the_agent_is_set_for_worker_0_only_and_told_each_new_round():
    cur = _curriculum()
    train0 = cur.next_episode(0)
    first = [('mode', 'train'), ('eval_action', ''), ('stage', 1)]
    assert agent_parameters(train0, 1, 2) == agent_parameters(train0, 2, 2) == first
    cur.begin(train0)
    train1 = cur.next_episode(1)
    assert train1.worker == 1 and agent_parameters(train1, 2, 2) == []
    cur.begin(train1)
    cur.report(train0.episode, False, 0.0, 5, worker=0)
    rounds = []
    for _ in range(2):  # one round of two evaluation episodes on worker 0
        plan = cur.next_episode(0)
        assert plan.evaluation
        params = dict(agent_parameters(plan, 2, cur.config.round_episodes))
        assert params['mode'] == 'eval'
        rounds.append(params['eval_round'])
        cur.begin(plan)
        cur.report(plan.episode, True, 0.0, 5, worker=0)
    assert rounds == [0, 0]
    # one worker: the messages of before (no eval_round; the agent has no snapshots then)
    assert 'eval_round' not in dict(agent_parameters(plan, 1, cur.config.round_episodes))
    assert sim_parameters(plan) == [('seed', plan.seed), ('traffic', plan.traffic),
                                    ('start_s', plan.start_s), ('evaluation', True)]


def test_the_watchdog_resets_restarts_aborts_and_reconfigures_a_quiet_worker():
    slot = Slot(worker_names(0, 1))
    slot.set_phase(Phase.RESETTING, now=100.0)
    assert watch(slot, 102.9, 10.0) is None
    assert watch(slot, 103.1, 10.0) is Watch.RESET_AGAIN
    slot.set_phase(Phase.RUNNING, now=104.0)
    slot.steps, slot.last_status = 1, 104.0
    assert watch(slot, 105.9, 10.0) is None
    assert watch(slot, 106.1, 10.0) is Watch.RESTART      # only step 0 was answered
    slot.steps = 5
    assert watch(slot, 113.9, 10.0) is None
    assert watch(slot, 114.1, 10.0) is Watch.ABORT
    slot.set_phase(Phase.CONFIGURING, now=200.0)
    assert watch(slot, 209.0, 10.0) is None
    assert watch(slot, 210.5, 10.0) is Watch.RECONFIGURE
    for phase in (Phase.IDLE, Phase.CHECKPOINTING, Phase.AWAITING_RECORDER):
        slot.set_phase(phase, now=0.0)
        assert watch(slot, 1e6, 10.0) is None                # waits are not stalls


def test_overlapping_checkpoints_never_write_an_older_state_after_a_newer_one():
    log = Checkpoints()
    a, b = log.due('state after 10'), log.due('state after 11')
    assert log.in_flight == 2
    assert log.replied(b, True) == 'state after 11'
    assert log.replied(a, True) is None                  # came back late: older, not written
    c = log.due('state after 12')
    assert log.replied(c, False) is None                 # a failed save writes nothing
    d = log.due('state after 13')
    assert log.replied(d, True) == 'state after 13' and log.in_flight == 0


def test_the_agent_hears_of_the_idle_workers_by_number():
    slots = [Slot(worker_names(k, 3)) for k in range(3)]
    assert idle_workers(slots) == ''
    slots[1].set_phase(Phase.IDLE)
    slots[2].set_phase(Phase.IDLE)
    assert idle_workers(slots) == '1,2'


def test_a_silent_remote_worker_is_lost_in_any_phase_that_waits_on_it_and_a_local_one_never():
    slot = Slot(worker_names(1, 2))
    slot.set_phase(Phase.IDLE, now=0.0)
    slot.set_phase(Phase.CONFIGURING, now=100.0)     # asked again after a pause: silent since
    assert slot.heard == 100.0
    assert watch(slot, 109.9, 10.0, remote=True) is None
    assert watch(slot, 110.1, 10.0, remote=True) is Watch.LOSE
    assert watch(slot, 110.1, 10.0) is Watch.RECONFIGURE   # local: asked again, as before
    # Resets asked again do not count as the worker's life: only an answer does.
    slot.set_phase(Phase.RESETTING, now=103.0)
    slot.set_phase(Phase.RESETTING, now=106.0)
    assert watch(slot, 110.1, 10.0, remote=True) is Watch.LOSE
    assert watch(slot, 110.1, 10.0) is Watch.RESET_AGAIN
    slot.hear(108.0)                                  # the reset replied
    slot.set_phase(Phase.RUNNING, now=108.0)
    slot.steps, slot.last_status = 30, 108.0
    assert watch(slot, 117.9, 10.0, remote=True) is None
    assert watch(slot, 118.1, 10.0, remote=True) is Watch.LOSE   # not ABORT: it is gone
    assert watch(slot, 118.1, 10.0) is Watch.ABORT
    # Checkpointing or waiting for the recorder is not its silence, and resumes it anew.
    slot.set_phase(Phase.CHECKPOINTING, now=118.0)
    assert watch(slot, 500.0, 10.0, remote=True) is None
    slot.set_phase(Phase.CONFIGURING, now=500.0)
    assert watch(slot, 505.0, 10.0, remote=True) is None
    slot.set_phase(Phase.LOST, now=520.0)
    assert watch(slot, 1e6, 10.0, remote=True) is None    # lost: nothing more to do


def test_lost_workers_are_idle_to_the_agent_and_the_run_ends_when_none_has_an_episode():
    slots = [Slot(worker_names(k, 3)) for k in range(3)]
    slots[2].set_phase(Phase.LOST)
    assert idle_workers(slots) == '2' and not without_episode(slots)
    slots[1].set_phase(Phase.IDLE)
    assert idle_workers(slots) == '1,2' and not without_episode(slots)
    slots[0].set_phase(Phase.IDLE)
    assert without_episode(slots)


def test_a_lost_worker_is_asked_whether_it_is_back_only_while_its_nodes_are_in_the_graph():
    slot = Slot(worker_names(1, 2))
    assert not probe_due(slot, True, 0.0)             # not lost
    slot.set_phase(Phase.LOST, now=10.0)
    assert not probe_due(slot, False, 10.0)           # nothing of it in the graph
    assert probe_due(slot, True, 10.0)
    slot.probed = 10.0
    assert not probe_due(slot, True, 10.0 + PROBE_EVERY_S - 0.1)
    assert probe_due(slot, True, 10.0 + PROBE_EVERY_S)
    slot.set_phase(Phase.IDLE, now=20.0)              # back
    slot.set_phase(Phase.LOST, now=30.0)              # and lost again: asked at once
    assert slot.probed is None and probe_due(slot, True, 30.0)


def test_the_start_says_which_workers_it_waits_for_and_says_it_again_every_10_s():
    names = [worker_names(k, 3) for k in range(3)]
    assert waiting_line([1], {1}, names) == (
        'waiting for remote worker /w1 (start it with the `curla worker` command '
        '`curla train` printed)')
    assert waiting_line([0, 1, 2], {1, 2}, names) == (
        'waiting for remote workers /w1, /w2 (start them with the `curla worker` command '
        '`curla train` printed) and local worker /w0')
    notice = Notice(every_s=10.0)
    assert notice.due('a', 0.0) and not notice.due('a', 9.9) and notice.due('a', 10.0)
    assert notice.due('b', 10.5)                      # a new line at once
