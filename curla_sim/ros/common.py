"""Shared ROS 2 plumbing for every CuRLA node: QoS, stamps, named-value messages, main().

The project uses common_interfaces messages only. Scalars that travel together on one
step (control, vehicle status, collision, reward) are `sensor_msgs/JointState` records:
stamped, self-describing (`name[i]` labels `position[i]`) and cheap for a few values.
"""

import math
from collections.abc import Mapping, Sequence

import rclpy
from builtin_interfaces.msg import Time
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

# The lockstep chain: every message matters, a small queue is enough because the loop
# never has more than one step in flight. Both ends use this same profile.
LOCKSTEP_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
)

# What the nodes' readers of those topics keep: a lockstep topic never has more than one
# real message in flight, but a foreign publisher can flood it. A reader's history is
# shared by every writer, so a shallow one lets a flood push a real message out while its
# node is busy (a PPO update) or descheduled, and the loop stalls; 10 and 100 both did
# (docs/robustness.md has the floods and loads). Only a flood fills a deep one, so it costs
# nothing otherwise. Depth is not part of QoS matching: writers keep LOCKSTEP_QOS.
INPUT_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    history=HistoryPolicy.KEEP_LAST,
    depth=1000,
)

# Latched topics (episode summaries, configuration): late joiners get the last one.
LATCHED_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
)



def worker_prefix(node) -> str:
    """The node's namespace as a topic prefix: '' at the root, else e.g. '/w1'.

    A sim or encoder started under `--ros-args -r __ns:=/w1` (a rollout worker) so puts its
    per-worker topics (`topics.scoped`) under /w1; at the root they keep today's names.
    """
    namespace = node.get_namespace()
    return '' if namespace == '/' else namespace


def lean_publisher(node, msg_type, topic: str, qos: QoSProfile = LOCKSTEP_QOS):
    """A publisher without rclpy's default QoS event handlers (LOCKSTEP_QOS by default).

    Each handler is one more entity SingleThreadedExecutor re-adds to its wait set on every
    wake, a cost on every lockstep round trip (README, "Executors"). The handlers only log
    incompatible-QoS warnings, and every end of these topics uses the same profile. Every
    per-step topic is created with these two.
    """
    return node.create_publisher(
        msg_type, topic, qos,
        event_callbacks=PublisherEventCallbacks(use_default_callbacks=False))


def lean_subscription(node, msg_type, topic: str, callback,
                      qos: QoSProfile = INPUT_QOS, raw: bool = False):
    """A subscription without default QoS event handlers (see `lean_publisher`).

    INPUT_QOS by default: LOCKSTEP_QOS with a deeper history (see there).
    """
    return node.create_subscription(
        msg_type, topic, callback, qos, raw=raw,
        event_callbacks=SubscriptionEventCallbacks(use_default_callbacks=False))


def stamp_from_ns(ns: int) -> Time:
    """Convert integer nanoseconds of sim time to a `builtin_interfaces/Time`."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


def ns_from_stamp(stamp: Time) -> int:
    """Convert a `builtin_interfaces/Time` to integer nanoseconds (the join key)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def named_values(stamp: Time, values: Mapping[str, float], frame_id: str = '') -> JointState:
    """Pack named scalars into a stamped JointState (`name[i]` labels `position[i]`)."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.name = list(values.keys())
    msg.position = [float(v) for v in values.values()]
    return msg


def values_of(msg: JointState, names: Sequence[str] | None = None) -> dict[str, float]:
    """Unpack a JointState from `named_values`; with `names`, require exactly those keys."""
    values = dict(zip(msg.name, msg.position, strict=False))
    if names is not None:
        missing = [n for n in names if n not in values]
        if missing:
            raise KeyError(f'message lacks {missing}; it has {sorted(values)}')
        values = {n: values[n] for n in names}
    return values


def seconds_problem(name: str, value) -> str | None:
    """Why `value` is not a duration parameter (a finite number of seconds > 0), or None."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f'{name} must be a number of seconds, got {value!r}'
    if not (math.isfinite(value) and value > 0):
        return f'{name} must be finite and > 0 s, got {value!r}'
    return None


def exit_logger(node):
    """The logger for a node's last words (in `destroy_node`), also after Ctrl-C.

    rclpy's signal handler shuts the context down before `run_node` destroys the node; the
    node's own logger then still writes the line but also fails to publish it to /rosout
    (and says so on stderr). Then this is the `<node>.exit` logger, which has no /rosout.
    """
    if node.context.ok():
        return node.get_logger()
    return rclpy.logging.get_logger(f'{node.get_logger().name}.exit')


def make_executor(serves: bool = True):
    """The executor a CuRLA node spins: SingleThreadedExecutor for a node that serves.

    Never MultiThreadedExecutor (far slower on chained callbacks: README, "Executors").
    EventsExecutor is faster on topics, but on this rclpy build a service it serves never
    answers (seen with std_srvs/Trigger and the parameter services), so it is only for a
    node that serves nothing (`serves=False`: the recorder, created without parameter
    services). CURLA_EXECUTOR=events selects it for every node, for experiments.
    """
    import os

    if not serves or os.environ.get('CURLA_EXECUTOR') == 'events':
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor()


def run_node(node_factory, args=None, finished=None, serves: bool = True) -> None:
    """Jazzy-style main(): init, spin one node on the lockstep executor, shut down cleanly.

    With `finished(node) -> bool`, spinning stops once it holds (a node with an end).
    `serves=False` for a node created without parameter services and with no service of
    its own: it spins the EventsExecutor (`make_executor`).
    """
    run_nodes([node_factory], args=args, serves=serves,
              finished=None if finished is None else lambda nodes: finished(nodes[0]))


def run_nodes(node_factories, args=None, finished=None, serves: bool = True) -> None:
    """`run_node` for several nodes in one process: one context, one executor, one thread.

    The nodes are created in order and destroyed in reverse order; `finished(nodes)`
    ends the spin as in `run_node`. Several lockstep nodes in one process (`curla train
    --compose`) hand each other their messages without waking another process.
    """
    exit_with_launcher()
    rclpy.init(args=args)
    nodes = []
    try:
        for factory in node_factories:
            nodes.append(factory())
        executor = make_executor(serves)
        for node in nodes:
            executor.add_node(node)
        if finished is None:
            executor.spin()
        while finished is not None and rclpy.ok() and not finished(nodes):
            executor.spin_once(timeout_sec=0.2)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for node in reversed(nodes):
            node.destroy_node()
        rclpy.try_shutdown()


def exit_with_launcher() -> None:
    """When started by a launcher (`procs.PARENT_PID_ENV`), get SIGTERM when it dies.

    PR_SET_PDEATHSIG makes the kernel signal this process when its parent exits, however
    it exits (SIGKILL included); SIGTERM then shuts the node down cleanly (rclpy's signal
    handler), closing its files. If the launcher died before this ran, exit now.
    """
    import ctypes
    import os
    import signal
    import sys

    from curla_sim.ros.procs import PARENT_PID_ENV

    parent = os.environ.get(PARENT_PID_ENV)
    if not parent or not sys.platform.startswith('linux'):
        return
    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)
    if os.getppid() != int(parent):
        sys.exit(f'the launcher (pid {parent}) is gone; not starting')


def spin_until(executor, condition, timeout: float) -> bool:
    """Spin `executor` until `condition()` holds or `timeout` s pass; returns condition()."""
    import time

    end = time.monotonic() + timeout
    while not condition():
        remaining = end - time.monotonic()
        if remaining <= 0:
            break
        executor.spin_once(timeout_sec=min(0.1, remaining))
    return bool(condition())


def python_module_command(module: str, params: Mapping[str, object] = (),
                          params_file: str | None = None) -> list[str]:
    """Argv that starts `python -m module` with this venv's python and ROS parameters."""
    import sys

    argv = [sys.executable, '-m', module, '--ros-args']
    if params_file:
        argv += ['--params-file', str(params_file)]
    for name, value in dict(params).items():
        if isinstance(value, bool):
            value = 'true' if value else 'false'
        argv += ['-p', f'{name}:={value}']
    return argv


def reset_until_observed(executor, client, observed, attempts: int = 10,
                         wait: float = 2.0):
    """Call the sim's reset service until `observed()` holds (the step-0 messages arrived).

    Right after discovery the first messages on a volatile topic can be lost while the
    subscription is still matching; asking again is the simple, robust cure. Returns the
    last Trigger response; raises RuntimeError when nothing is observed.
    """
    from std_srvs.srv import Trigger

    if not client.wait_for_service(timeout_sec=30.0):
        raise RuntimeError(f'service {client.srv_name} did not appear within 30 s')
    for _ in range(attempts):
        future = client.call_async(Trigger.Request())
        if not spin_until(executor, future.done, 30.0):
            raise RuntimeError(f'{client.srv_name} did not answer within 30 s')
        response = future.result()
        if not response.success:
            raise RuntimeError(f'{client.srv_name} refused: {response.message}')
        if spin_until(executor, observed, wait):
            return response
    raise RuntimeError(f'no observation after {attempts} resets via {client.srv_name}')
