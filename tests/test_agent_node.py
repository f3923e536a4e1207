import numpy as np
import pytest
import torch
from rclpy.parameter import Parameter
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from curla_agent.ros.agent_node import AgentNode
from curla_agent.ros.latent_msgs import latent_msg
from curla_sim.ros import topics
from curla_sim.ros.common import (
    LOCKSTEP_QOS,
    named_values,
    ns_from_stamp,
    stamp_from_ns,
    values_of,
)

torch.set_num_threads(1)
Z = 64


@pytest.fixture
def graph(ros, tmp_path):
    agent = ros.add(AgentNode(context=ros.context, parameter_overrides=[
        Parameter('horizon', value=4), Parameter('batch_size', value=4),
        Parameter('checkpoint_dir', value=str(tmp_path)),
        Parameter('tensorboard_dir', value=str(tmp_path / 'tb')),
    ]))
    peer = ros.node('peer')
    got = {'control': [], 'metrics': []}
    peer.create_subscription(JointState, topics.CONTROL,
                             lambda m: got['control'].append(m), LOCKSTEP_QOS)
    peer.create_subscription(JointState, topics.AGENT_METRICS,
                             lambda m: got['metrics'].append(m), 10)
    pubs = {
        'latent': peer.create_publisher(Image, topics.LATENT, LOCKSTEP_QOS),
        'status': peer.create_publisher(JointState, topics.STATUS, LOCKSTEP_QOS),
        'reward': peer.create_publisher(JointState, topics.REWARD, LOCKSTEP_QOS),
    }
    ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    return agent, peer, ros, pubs, got


def send(pubs, ns, step, reward, done=0.0, latent=None, reward_step=None):
    stamp = stamp_from_ns(ns)
    lat = np.full(Z, 0.1, np.float32) if latent is None else latent
    img = latent_msg(lat, Header(stamp=stamp))
    status = {f: 0.0 for f in topics.STATUS_FIELDS}
    status.update(step=float(step), speed_mps=5.0)
    # reward first: the join must not depend on arrival order
    pubs['reward'].publish(named_values(stamp, dict(
        reward=reward, done=done, episode=0.0,
        step=float(step if reward_step is None else reward_step))))
    pubs['status'].publish(named_values(stamp, status))
    pubs['latent'].publish(img)


@pytest.mark.node
def test_control_same_stamp_and_horizon_update(graph, tmp_path):
    agent, _peer, ros, pubs, got = graph
    for k in range(5):
        ns = 1_000_000_000 + k * 50_000_000
        send(pubs, ns, k, reward=1.0)
        assert ros.spin_until(lambda k=k: len(got['control']) == k + 1)
        msg = got['control'][-1]
        assert ns_from_stamp(msg.header.stamp) == ns
        assert list(msg.name) == [*topics.CONTROL_FIELDS, 'brake']
        steer, throttle, brake = msg.position
        assert -1.0 <= steer <= 1.0 and 0.0 <= throttle <= 1.0 and brake == 0.0
    # steps 1..4 completed 4 transitions = one horizon -> one update, published
    assert ros.spin_until(lambda: len(got['metrics']) == 1)
    metrics = values_of(got['metrics'][0])
    assert metrics['n_updates'] == 1.0 and metrics['rollout_len'] == 4.0
    assert set(metrics) == set(topics.AGENT_METRICS_FIELDS)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / 'tb'))
    acc.Reload()
    # one point per update at step n_updates, equal to what /agent/metrics carried
    [point] = acc.Scalars('ppo/policy_loss')
    assert point.step == 1 and point.value == pytest.approx(metrics['policy_loss'])


@pytest.mark.node
def test_done_step_publishes_nothing(graph):
    _agent, _peer, ros, pubs, got = graph
    send(pubs, 10, 0, reward=0.0)
    assert ros.spin_until(lambda: len(got['control']) == 1)
    send(pubs, 20, 1, reward=-10.0, done=1.0)
    ros.spin_for(0.4)
    assert len(got['control']) == 1


@pytest.mark.node
def test_bad_input_is_dropped_and_the_real_parts_complete_the_step(graph):
    agent, _peer, ros, pubs, got = graph
    send(pubs, 10, 0, reward=0.0)
    assert ros.spin_until(lambda: len(got['control']) == 1)
    # Malformed parts stamped like step 1: none may complete the step or replace a real part.
    stamp = stamp_from_ns(20)
    for latent in (np.full(Z, np.nan, np.float32), np.zeros(Z - 1, np.float32)):
        pubs['latent'].publish(latent_msg(latent, Header(stamp=stamp)))
    no_speed = {f: 0.0 for f in topics.STATUS_FIELDS if f != 'speed_mps'}
    pubs['status'].publish(named_values(stamp, no_speed))
    pubs['reward'].publish(named_values(stamp, dict(reward=float('nan'), done=0.0,
                                                    truncated=0.0, episode=0.0, step=1.0)))
    assert ros.spin_until(lambda: agent.drops.total == 4)
    assert agent.drops.counts == {'latent not finite': 1, 'latent wrong size': 1,
                                  'status missing fields': 1, 'reward not finite': 1}
    ros.spin_for(0.3)
    assert len(got['control']) == 1
    send(pubs, 20, 1, reward=1.0)
    assert ros.spin_until(lambda: len(got['control']) == 2)
    assert len(agent.agent.learner.buffer) == 1  # step 0 -> 1, with the real parts
    # Replays of step 1 (stamp already handled) and a stale step 0 change nothing.
    send(pubs, 20, 1, reward=1.0)
    send(pubs, 10, 0, reward=0.0)
    assert ros.spin_until(lambda: agent.drops.counts.get('latent stale stamp') == 1)
    assert agent.drops.counts['status duplicate'] == 1 and agent.drops.counts[
        'reward duplicate'] == 1
    assert len(got['control']) == 2 and len(agent.agent.learner.buffer) == 1
    # A reward that names another step is not used: the transition into step 2 is dropped.
    send(pubs, 30, 2, reward=1.0, reward_step=5)
    assert ros.spin_until(lambda: len(got['control']) == 3)
    assert agent.drops.counts['reward mismatch'] == 1
    # The agent dropped the transition (its warning says 'reward missing').
    assert len(agent.agent.learner.buffer) == 1 and agent.agent.n_dropped == 1


@pytest.mark.node
def test_mode_parameter_and_services(graph, tmp_path):
    agent, peer, ros, _pubs, _got = graph
    result = agent.set_parameters([Parameter('mode', value='explore')])[0]
    assert not result.successful and "'train', 'eval'" in result.reason
    assert not agent.set_parameters([Parameter('horizon', value=8)])[0].successful
    for bad in (float('nan'), -1.0, 0.0, float('inf')):
        result = agent.set_parameters([Parameter('reward_timeout_s', value=bad)])[0]
        assert not result.successful and 'finite and > 0' in result.reason
    result = agent.set_parameters([Parameter('load_on_start', value=True)])[0]
    assert not result.successful and 'fixed once the agent is built' in result.reason
    assert agent.set_parameters([Parameter('reward_timeout_s', value=0.5)])[0].successful
    assert agent.join.timeout_s == 0.5
    assert agent.set_parameters([Parameter('mode', value='eval')])[0].successful
    assert agent.agent.mode.value == 'eval'
    for name in (topics.AGENT_SAVE, topics.AGENT_LOAD):
        client = peer.create_client(Trigger, name)
        assert ros.spin_until(client.service_is_ready)
        future = client.call_async(Trigger.Request())
        assert ros.spin_until(future.done)
        assert future.result().success, future.result().message
    assert (tmp_path / 'agent.pt').is_file()


@pytest.mark.node
def test_a_save_asked_before_the_episodes_last_step_waits_for_it(graph, tmp_path):
    # The trainer asks for a checkpoint at an episode's end; the done step's latent, status
    # and reward can reach the agent after that request. The save must wait for them, so
    # that the checkpoint keeps the rollout (a resume then trains on as the run would).
    from curla_agent.ppo.checkpoint import load_checkpoint

    agent, peer, ros, pubs, got = graph
    send(pubs, 10, 0, reward=0.0)
    assert ros.spin_until(lambda: len(got['control']) == 1)
    client = peer.create_client(Trigger, topics.AGENT_SAVE)
    assert ros.spin_until(client.service_is_ready)
    future = client.call_async(Trigger.Request())
    ros.spin_for(0.3)
    assert not future.done()  # waiting for step 1, the transition of step 0's action
    send(pubs, 20, 1, reward=-10.0, done=1.0)
    assert ros.spin_until(future.done)
    assert future.result().success, future.result().message
    state = load_checkpoint(tmp_path / 'agent.pt')
    assert 'rollouts' in state and state['rollouts'][0]['dones'][:1].tolist() == [True]
    # with no step coming, it saves after reward_timeout_s, without the rollout
    assert agent.set_parameters([Parameter('reward_timeout_s', value=0.3)])[0].successful
    send(pubs, 30, 0, reward=0.0)
    assert ros.spin_until(lambda: len(got['control']) == 2)
    future = client.call_async(Trigger.Request())
    assert ros.spin_until(future.done, timeout=3.0)
    assert future.result().success
    assert 'rollouts' not in load_checkpoint(tmp_path / 'agent.pt')
    assert agent._rest is None


@pytest.mark.node
def test_missing_reward_times_out_and_acts(graph):
    agent, _peer, ros, pubs, got = graph
    assert agent.set_parameters([Parameter('reward_timeout_s', value=0.3)])[0].successful
    send(pubs, 10, 0, reward=0.0)
    assert ros.spin_until(lambda: len(got['control']) == 1)
    stamp = stamp_from_ns(20)
    img = latent_msg(np.zeros(Z, np.float32), Header(stamp=stamp))
    status = {f: 0.0 for f in topics.STATUS_FIELDS}
    status['step'] = 1.0
    pubs['status'].publish(named_values(stamp, status))
    pubs['latent'].publish(img)
    assert ros.spin_until(lambda: len(got['control']) == 2, timeout=3.0)
    assert ns_from_stamp(got['control'][-1].header.stamp) == 20
    assert agent.agent.n_dropped == 1  # the transition into step 1: 'reward missing'
    assert len(agent.agent.learner.buffer) == 0


@pytest.mark.node
def test_two_workers_get_controls_on_their_own_topics_and_a_held_step_is_answered_late(ros):
    agent = ros.add(AgentNode(context=ros.context, parameter_overrides=[
        Parameter('horizon', value=2), Parameter('batch_size', value=2),
        Parameter('workers', value=2), Parameter('hold_timeout_s', value=30.0),
    ]))
    peer = ros.node('peer')
    got = {0: [], 1: []}
    pubs = {}
    for k in (0, 1):
        ns = topics.worker_namespace(k, 2)
        peer.create_subscription(JointState, topics.scoped(topics.CONTROL, ns),
                                 lambda m, k=k: got[k].append(m), LOCKSTEP_QOS)
        pubs[k] = {part: peer.create_publisher(msg_type, topics.scoped(name, ns), LOCKSTEP_QOS)
                   for part, msg_type, name in (('latent', Image, topics.LATENT),
                                                ('status', JointState, topics.STATUS),
                                                ('reward', JointState, topics.REWARD))}
    ros.spin_until(lambda: all(p.get_subscription_count() > 0
                               for k in pubs for p in pubs[k].values()))
    assert agent.get_parameter('workers').value == 2
    # worker 0: steps 0, 1 answered; step 2 completes its horizon of 2 -> held, no control
    for step in range(3):
        send(pubs[0], 100 + step, step, reward=1.0)
        if step < 2:
            assert ros.spin_until(lambda step=step: len(got[0]) == step + 1)
    ros.spin_for(0.4)
    assert len(got[0]) == 2 and got[1] == [] and agent.agent.learner.n_updates == 0
    # worker 1 fills its horizon: one update, then worker 0's held step 2 gets its control
    for step in range(3):
        send(pubs[1], 200 + step, step, reward=1.0)
        assert ros.spin_until(lambda step=step: len(got[1]) == step + 1)
    assert ros.spin_until(lambda: len(got[0]) == 3)
    assert agent.agent.learner.n_updates == 1
    assert ns_from_stamp(got[0][-1].header.stamp) == 102  # the held step's own stamp
    assert [ns_from_stamp(m.header.stamp) for m in got[1]] == [200, 201, 202]


@pytest.mark.node
def test_a_new_eval_round_takes_a_new_snapshot_and_the_same_round_keeps_it(ros):
    agent = ros.add(AgentNode(context=ros.context, parameter_overrides=[
        Parameter('workers', value=2)]))

    def evaluate(round_):
        result = agent.set_parameters([Parameter('mode', value='eval'),
                                       Parameter('eval_action', value=''),
                                       Parameter('eval_round', value=round_)])
        assert all(r.successful for r in result)
        return agent.agent.workers[0].snapshot

    first = evaluate(0)
    assert first is not None
    assert evaluate(0) is first                 # the round's next episode: its snapshot
    assert evaluate(1) is not first             # the next round, straight after: a new one
    bad = agent.set_parameters([Parameter('eval_round', value='x')])[0]
    assert not bad.successful and agent.agent.workers[0].snapshot is not first


def test_the_trainers_stage_2_anchors_the_policy_once_with_anchor_coef(ros):
    plain = ros.add(AgentNode(context=ros.context))
    anchored = ros.add(AgentNode(context=ros.context, namespace='/b', parameter_overrides=[
        Parameter('anchor_coef', value=1.0)]))
    for node in (plain, anchored):
        assert node.set_parameters([Parameter('stage', value=1)])[0].successful
        assert node.agent.learner.anchor_model is None
        assert node.set_parameters([Parameter('mode', value='train'),
                                    Parameter('stage', value=2)])[1].successful
    assert plain.agent.learner.anchor_model is None
    anchor = anchored.agent.learner.anchor_model
    assert anchor is not None
    assert anchored.set_parameters([Parameter('stage', value=2)])[0].successful
    assert anchored.agent.learner.anchor_model is anchor  # the switch's, kept
    assert not anchored.set_parameters([Parameter('stage', value='2')])[0].successful


def _worker_peer(ros, worker: int, workers: int):
    """A peer node on one worker's topics: (the controls it got, its latent, status and
    reward publishers), matched with the agent."""
    peer = ros.node('peer')
    got = []
    ns = topics.worker_namespace(worker, workers)
    peer.create_subscription(JointState, topics.scoped(topics.CONTROL, ns), got.append,
                             LOCKSTEP_QOS)
    pubs = {part: peer.create_publisher(msg_type, topics.scoped(name, ns), LOCKSTEP_QOS)
            for part, msg_type, name in (('latent', Image, topics.LATENT),
                                         ('status', JointState, topics.STATUS),
                                         ('reward', JointState, topics.REWARD))}
    ros.spin_until(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()))
    return got, pubs


@pytest.mark.node
def test_held_workers_do_not_wait_for_a_worker_the_trainer_calls_idle(ros):
    from curla_agent.ros.agent_node import parse_workers

    assert parse_workers('') == frozenset() and parse_workers('1, 3') == {1, 3}
    agent = ros.add(AgentNode(context=ros.context, parameter_overrides=[
        Parameter('horizon', value=2), Parameter('batch_size', value=2),
        Parameter('workers', value=2), Parameter('hold_timeout_s', value=30.0),
    ]))
    got, pubs = _worker_peer(ros, 0, 2)
    for step in range(3):  # step 2 completes worker 0's horizon: held for worker 1's
        send(pubs, 100 + step, step, reward=1.0)
        if step < 2:
            assert ros.spin_until(lambda step=step: len(got) == step + 1)
    ros.spin_for(0.4)
    assert len(got) == 2 and agent.agent.holds
    bad = agent.set_parameters([Parameter('idle_workers', value='x')])[0]
    assert not bad.successful and 'comma-separated worker numbers' in bad.reason
    assert agent.set_parameters([Parameter('idle_workers', value='1')])[0].successful
    assert ros.spin_until(lambda: len(got) == 3, timeout=2.0)   # not after hold_timeout_s
    assert agent.agent.learner.n_updates == 1 and not agent.agent.holds
    assert ns_from_stamp(got[-1].header.stamp) == 102


@pytest.mark.node
def test_a_worker_back_from_idle_is_answered_though_its_new_sims_clock_starts_again(ros):
    # A remote worker lost and started again runs a new sim: its stamps begin at 0 again,
    # below the last one the agent handled of it, and must not be dropped as stale.
    agent = ros.add(AgentNode(context=ros.context, parameter_overrides=[
        Parameter('workers', value=2)]))
    got, pubs = _worker_peer(ros, 1, 2)
    for step in range(2):
        send(pubs, 5000 + step, step, reward=1.0)
        assert ros.spin_until(lambda step=step: len(got) == step + 1)
    send(pubs, 100, 0, reward=0.0)                  # the clock went back, still "running"
    ros.spin_for(0.4)
    assert len(got) == 2                            # stale: dropped, as before
    assert agent.set_parameters([Parameter('idle_workers', value='1')])[0].successful
    assert agent.set_parameters([Parameter('idle_workers', value='')])[0].successful
    send(pubs, 200, 0, reward=0.0)                  # its new sim's step 0
    assert ros.spin_until(lambda: len(got) == 3)
    assert ns_from_stamp(got[-1].header.stamp) == 200
