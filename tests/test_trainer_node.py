import json
import time

import pytest
from rcl_interfaces.msg import SetParametersResult
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from curla_sim.ros import topics
from curla_sim.ros.common import LATCHED_QOS, LOCKSTEP_QOS, ns_from_stamp, values_of
from curla_sim.ros.convert import control_msg

pytestmark = pytest.mark.node


def _run(ros, tmp_path, drop_first=False, extra=(), before_trainer=lambda: None):
    from curla_sim.ros.sim_node import SimNode
    from curla_trainer.metrics import read_records
    from curla_trainer.ros.trainer_node import Phase, TrainerNode

    ros.add(SimNode(context=ros.context))
    # A stand-in agent: full throttle on every state that is not done, and a `mode`
    # parameter and a save service for the trainer to drive.
    agent = ros.node('curla_agent')
    agent.declare_parameter('mode', 'train')
    modes, rewards, summaries, saves, dropped = [], [], [], [], []
    control = agent.create_publisher(JointState, topics.CONTROL, LOCKSTEP_QOS)

    def on_reward(msg):
        if drop_first and not dropped:
            dropped.append(msg)  # as if this node had not matched yet: step 0 is lost
            return
        rewards.append(msg)
        modes.append(agent.get_parameter('mode').value)
        if values_of(msg)['done'] < 0.5:
            control.publish(control_msg(msg.header.stamp, (0.0, 1.0)))

    def on_save(request, response):
        saves.append(time.monotonic())
        response.success = True
        return response

    agent.create_subscription(JointState, topics.REWARD, on_reward, LOCKSTEP_QOS)
    # The trainer waits for every lockstep topic to have its other end, the encoder's too.
    agent.create_subscription(Image, topics.IMAGE, lambda _: None, LOCKSTEP_QOS)
    agent.create_publisher(Image, topics.LATENT, LOCKSTEP_QOS)
    agent.create_subscription(Image, topics.LATENT, lambda _: None, LOCKSTEP_QOS)
    agent.create_subscription(String, topics.EPISODE, summaries.append, LATCHED_QOS)
    agent.create_service(Trigger, topics.AGENT_SAVE, on_save)
    statuses = []
    agent.create_subscription(JointState, topics.STATUS, statuses.append, LOCKSTEP_QOS)
    before_trainer()
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[*extra,
        Parameter('run_dir', value=str(tmp_path / 'run')),
        Parameter('train_episodes', value=2), Parameter('switch_episode', value=1),
        Parameter('eval_every', value=2), Parameter('max_episode_steps', value=15),
        Parameter('checkpoint_every', value=1), Parameter('traffic', value=2),
    ]))
    assert ros.spin_until(lambda: trainer.phase is Phase.FINISHED, timeout=60.0)
    for _ in range(20):
        ros.spin_once(timeout_sec=0.01)
    ros.close()  # the trainer closes its metrics files with the node
    return read_records(tmp_path / 'run' / 'metrics.csv'), statuses, rewards, modes, summaries, \
        saves


def test_trainer_node_runs_episodes_against_the_sim(ros, tmp_path):
    records, statuses, rewards, modes, summaries, saves = _run(ros, tmp_path)
    # Two training episodes, then the evaluation they earned; stage 2 from episode 1.
    assert [(r.evaluation, r.stage, r.traffic) for r in records] == [
        (False, 1, 0), (False, 2, 2), (True, 2, 2)]
    assert all(r.termination.value == 'step_cap' and r.steps == 15 for r in records)
    # Every reward answers a status with the same stamp; one per state, none twice.
    status_stamps = [ns_from_stamp(m.header.stamp) for m in statuses]
    reward_stamps = [ns_from_stamp(m.header.stamp) for m in rewards]
    assert reward_stamps == status_stamps and len(set(reward_stamps)) == 3 * 16
    done = [values_of(m)['done'] for m in rewards]
    assert sum(done) == 3 and done[15] == 1.0 and done[31] == 1.0
    # A step cap is a truncation (the agent bootstraps it), not a terminal state.
    truncated = [values_of(m)['truncated'] for m in rewards]
    assert truncated == done
    assert values_of(rewards[0])['reward'] == 0.0  # step 0 belongs to no transition
    # The agent was switched to eval for the evaluation episode and back.
    assert set(modes[:32]) == {'train'} and set(modes[32:]) == {'eval'}
    assert [json.loads(s.data)['episode'] for s in summaries][-1] == 2
    assert len(saves) == 3  # checkpoint_every=1
    state = json.loads((tmp_path / 'run' / 'trainer_state.json').read_text())
    assert state['state']['episodes_done'] == 3


def test_a_lost_step_0_restarts_the_episode_instead_of_aborting_it(ros, tmp_path):
    records, statuses, rewards, *_ = _run(ros, tmp_path, drop_first=True)
    assert [r.termination.value for r in records] == ['step_cap'] * 3
    # The lost step 0 was answered by a fresh reset: one status more than rewards seen.
    assert len(statuses) == len(rewards) + 1 == 3 * 16 + 1


def test_the_recorder_node_keeps_frames_by_episode_kind_and_gets_the_last_summary(ros,
                                                                                  tmp_path):
    from curla_trainer.bag.analyze import analyze_bag, compare_records
    from curla_trainer.bag.cdr import joint_state_values, leading_stamp_ns
    from curla_trainer.bag.reader import BagReader
    from curla_trainer.ros.recorder_node import RecorderNode

    bag = tmp_path / 'bag'

    def recorder():
        ros.add(RecorderNode(context=ros.context, parameter_overrides=[
            Parameter('bag_dir', value=str(bag)), Parameter('camera_every_train', value=10)]))

    records, statuses, *_ = _run(ros, tmp_path, extra=[Parameter('bag_dir', value=str(bag))],
                                 before_trainer=recorder)
    steps = {}
    frames = []
    for msg in BagReader(bag).messages([topics.STATUS, topics.IMAGE]):
        if msg.topic == topics.STATUS:
            stamp, v = joint_state_values(msg.data)
            steps[stamp] = (int(v['episode']), v['eval'] >= 0.5, int(v['step']))
        else:
            frames.append(leading_stamp_ns(msg.data))  # written before its status
    frames = [steps.get(stamp) for stamp in frames]
    # Every status is in the bag (the trainer waited for the recorder before step 0) ...
    assert len(steps) == len(statuses) == 3 * 16
    # ... with frames of steps 0 and 10 of the training episodes, all 16 of the evaluation
    episodes = sorted({e for e, _, _ in steps.values()})
    want = [(e, False, k) for e in episodes[:2] for k in (0, 10)] + [
        (episodes[2], True, k) for k in range(16)]
    assert frames == want
    # ... and the last reward and summary arrived before the bag closed.
    analyses, warnings = analyze_bag(bag)
    assert warnings == [] and [a.complete for a in analyses] == [True] * 3
    for analysis, live in zip(analyses, records, strict=True):
        assert compare_records(analysis.record, live) == {}


def test_without_its_recorder_the_trainer_starts_after_recorder_wait_s(ros, tmp_path):
    t0 = time.monotonic()
    records, *_ = _run(ros, tmp_path, extra=[Parameter('bag_dir', value=str(tmp_path / 'b')),
                                             Parameter('recorder_wait_s', value=2.0)])
    assert len(records) == 3
    assert time.monotonic() - t0 > 2.0 + 1.0    # recorder_wait_s, then settle_s
    assert not (tmp_path / 'b').exists()        # the trainer itself records nothing


def test_trainer_checks_its_stall_timeout_and_serves_no_parameters(ros):
    from curla_trainer.errors import ConfigError
    from curla_trainer.ros.trainer_node import TrainerNode

    with pytest.raises(ConfigError, match='stall_timeout_s must be finite and > 0'):
        TrainerNode(context=ros.context, parameter_overrides=[
            Parameter('stall_timeout_s', value=-1.0)])
    trainer = ros.add(TrainerNode(context=ros.context))
    # It spins the EventsExecutor, which never answers a service it serves on this rclpy:
    # a parameter service would take a request and leave the caller waiting.
    served = [service.srv_name for service in trainer.services]
    assert not [name for name in served if 'parameter' in name], served


@pytest.mark.parametrize('bag', [False, True], ids=['no-bag', 'bag'])
def test_two_workers_each_run_their_own_sim_and_share_the_curriculum(ros, tmp_path, bag):
    from curla_sim.ros.sim_node import SimNode
    from curla_trainer.metrics import read_records
    from curla_trainer.ros.trainer_node import Phase, TrainerNode

    # Two sims under /w0 and /w1 and a stand-in agent for both: full throttle.
    for k in (0, 1):
        ros.add(SimNode(context=ros.context, namespace=topics.worker_namespace(k, 2)))
    agent = ros.node('curla_agent')
    for name, value in (('mode', 'train'), ('eval_action', ''), ('eval_round', -1),
                        ('stage', 1), ('idle_workers', '')):
        agent.declare_parameter(name, value)
    rewards, modes, saves, idle = {0: [], 1: []}, [], [], []
    agent.add_on_set_parameters_callback(lambda params: (idle.extend(
        p.value for p in params if p.name == 'idle_workers'), SetParametersResult(
        successful=True))[1])
    agent.create_service(Trigger, topics.AGENT_SAVE,
                         lambda req, res: (saves.append(1), setattr(res, 'success', True))
                         and res)
    for k in (0, 1):
        ns = topics.worker_namespace(k, 2)
        control = agent.create_publisher(JointState, topics.scoped(topics.CONTROL, ns),
                                         LOCKSTEP_QOS)

        def on_reward(msg, k=k, control=control):
            rewards[k].append(values_of(msg))
            if k == 0:
                modes.append((agent.get_parameter('mode').value,
                              agent.get_parameter('eval_round').value))
            if values_of(msg)['done'] < 0.5:
                control.publish(control_msg(msg.header.stamp, (0.0, 1.0)))

        agent.create_subscription(JointState, topics.scoped(topics.REWARD, ns), on_reward,
                                  LOCKSTEP_QOS)
        agent.create_subscription(Image, topics.scoped(topics.IMAGE, ns), lambda _: None,
                                  LOCKSTEP_QOS)
        agent.create_publisher(Image, topics.scoped(topics.LATENT, ns), LOCKSTEP_QOS)
        agent.create_subscription(Image, topics.scoped(topics.LATENT, ns), lambda _: None,
                                  LOCKSTEP_QOS)
        agent.create_subscription(JointState, topics.scoped(topics.STATUS, ns),
                                  lambda _: None, LOCKSTEP_QOS)
    extra = []
    if bag:
        # the recorder of both workers (the trainer waits for its readers of each one's)
        from curla_trainer.ros.recorder_node import RecorderNode

        ros.add(RecorderNode(context=ros.context, parameter_overrides=[
            Parameter('bag_dir', value=str(tmp_path / 'bag')), Parameter('workers', value=2),
            Parameter('camera_every_train', value=5)]))
        extra = [Parameter('bag_dir', value=str(tmp_path / 'bag'))]
    trainer = ros.add(TrainerNode(context=ros.context, parameter_overrides=[
        Parameter('run_dir', value=str(tmp_path / 'run')), Parameter('workers', value=2),
        Parameter('total_steps', value=100), Parameter('max_episode_steps', value=15),
        Parameter('eval_every_steps', value=40), Parameter('checkpoint_every', value=1),
        *extra,
    ]))
    assert ros.spin_until(lambda: trainer.phase is Phase.FINISHED, timeout=60.0)
    for _ in range(20):
        ros.spin_once(timeout_sec=0.01)
    ros.close()
    records = read_records(tmp_path / 'run' / 'metrics.csv')
    train = [r for r in records if not r.evaluation]
    assert {r.worker for r in train} == {0, 1}
    assert all(r.worker == 0 for r in records if r.evaluation) and len(records) > len(train)
    assert sorted(r.episode for r in records) == list(range(len(records)))
    assert sum(r.steps for r in train) == 100 and max(r.total_steps for r in records) == 100
    # every reward went to its own worker, one done per episode of that worker
    for k in (0, 1):
        assert sum(v['done'] for v in rewards[k]) == sum(r.worker == k for r in records)
    # worker 0 was switched to eval for its rounds, each round named
    assert {m for m, _ in modes} == {'train', 'eval'}
    assert all(r >= 0 for m, r in modes if m == 'eval')
    assert len(saves) == len(records)  # checkpoint_every=1
    # at the end the budget is promised to the episodes in flight: the agent hears of the
    # workers left without one (and does not hold the others for them)
    assert idle and all(v in ('0', '1') for v in idle)
    state = json.loads((tmp_path / 'run' / 'trainer_state.json').read_text())
    assert state['state']['episodes_done'] == len(records)
    assert state['state']['train_steps'] == 100
    if bag:
        _check_two_worker_bag(tmp_path / 'bag', records)


def _check_two_worker_bag(bag, records):
    """The bag has every state of both workers, each one's frames by its own episodes'
    kind, and gives back metrics.csv, row for row, worker for worker."""
    from curla_trainer.bag.analyze import analyze_bag, compare_records
    from curla_trainer.bag.cdr import joint_state_values, leading_stamp_ns
    from curla_trainer.bag.reader import BagReader

    analyses, warnings = analyze_bag(bag)
    assert warnings == [] and all(a.complete for a in analyses)
    # in the order of the trainer's numbers (metrics.csv's rows are in the order they ended)
    records = sorted(records, key=lambda r: r.episode)
    assert [(a.record.episode, a.record.worker) for a in analyses] == [
        (r.episode, r.worker) for r in records]
    for analysis, live in zip(analyses, records, strict=True):
        assert compare_records(analysis.record, live) == {}
    for k in (0, 1):
        status, image = (topics.scoped(t, f'/w{k}') for t in (topics.STATUS, topics.IMAGE))
        steps, frames = {}, []
        for msg in BagReader(bag).messages([status, image]):
            if msg.topic == status:
                stamp, v = joint_state_values(msg.data)
                steps[stamp] = (v['eval'] >= 0.5, int(v['step']))
            else:
                frames.append(leading_stamp_ns(msg.data))
        assert len(steps) == sum(r.steps + 1 for r in records if r.worker == k)
        want = sorted(s for s, (ev, step) in steps.items() if ev or step % 5 == 0)
        assert sorted(frames) == want
