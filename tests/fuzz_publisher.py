"""A foreign publisher for tests/test_fuzz_graph.py: bad and wrong messages on every topic.

Run as `python tests/fuzz_publisher.py --rate 300 --seed 0` in the graph's ROS domain; it
publishes until SIGTERM (or SIGINT) and then prints what it sent, per kind, as one JSON line.

It listens to the graph (status, image, latent, reward, control) to know the current step,
and publishes, one message per timer tick (cycling through KINDS), on each topic a node
subscribes to: wrong image sizes and encodings, truncated data, NaN/inf/out-of-range
values, JointStates missing names or with more names than positions, statuses and rewards
for another episode, stale stamps, stamps off the sim's grid; and it re-publishes every real
message once right after it (a duplicate). Malformed messages carry the current step's
exact stamp (the strongest case: only the content can reject them).

What it deliberately does not send (README "Robustness": not defended): a well-formed
message stamped exactly like a step the graph has not handled yet (the next one, or the
current one before its real part arrives), and well-formed parts of one step on two topics
at the same new stamp (latent + status, which the agent would join). Every well-formed
message stamped ahead of the graph gets a stamp of its own, off the sim's 50 ms grid.
"""

import argparse
import json
import math
import signal
import sys
from collections import OrderedDict

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import Image, JointState

from curla_sim.ros import topics
from curla_sim.ros.common import (
    LOCKSTEP_QOS,
    named_values,
    ns_from_stamp,
    stamp_from_ns,
    values_of,
)

TAG = 'fuzz'
"""frame_id of the fuzzer's own messages, so it does not take them for the graph's."""
PERIOD_NS = 50_000_000
H, W, Z = 80, 160, 64

KINDS = (
    'control missing', 'control nan', 'control inf', 'control range', 'control uneven',
    'control stale', 'control future',
    'status missing episode', 'status nan', 'status range', 'status uneven',
    'status stale', 'status future', 'status other episode',
    'reward missing', 'reward nan', 'reward range', 'reward uneven', 'reward stale',
    'reward other episode',
    'image size', 'image encoding', 'image truncated', 'image step', 'image stale',
    'image future',
    'latent size', 'latent encoding', 'latent truncated', 'latent nan', 'latent bigendian',
    'latent stale', 'latent future',
)
STALE_KINDS = {k for k in KINDS if 'stale' in k} | {'status other episode'}
"""Stamped before the current step: skipped until there is one (before the run's first
steps they would share a stamp that is new to the agent, like a real step's)."""


class Fuzzer(Node):
    """Publishes KINDS round robin at `rate` Hz and replays each real message once."""

    def __init__(self, rate: float, seed: int):
        super().__init__('curla_fuzzer')
        self.rng = np.random.default_rng(seed)
        self.sent: dict[str, int] = {}
        self.pubs = {
            'control': self.create_publisher(JointState, topics.CONTROL, LOCKSTEP_QOS),
            'status': self.create_publisher(JointState, topics.STATUS, LOCKSTEP_QOS),
            'reward': self.create_publisher(JointState, topics.REWARD, LOCKSTEP_QOS),
            'image': self.create_publisher(Image, topics.IMAGE, LOCKSTEP_QOS),
            'latent': self.create_publisher(Image, topics.LATENT, LOCKSTEP_QOS),
        }
        self.last: dict[str, object] = {}
        # Stamps replayed per topic: our replay comes back to us too, and under load only
        # after the next real message, so "the last one" is not enough (it looped).
        self._replayed: dict[str, OrderedDict[int, None]] = {}
        self._offgrid = 0
        # Only status at first: the trainer starts once every lockstep topic has both ends,
        # counting any node's, so the fuzzer's reader of, say, /trainer/reward could stand
        # in for the agent's and let the first step 0 go out before the agent listens. The
        # other readers (for the replays) come with the first real status.
        self.create_subscription(JointState, topics.STATUS, self._listener('status'),
                                 LOCKSTEP_QOS)
        self._listening = False
        self.frames = [self.rng.integers(0, 256, (H, W, 3), np.uint8).tobytes()
                       for _ in range(4)]
        self._tick_n = 0
        self.create_timer(1.0 / rate, self._tick)

    # -- the graph's state ------------------------------------------------------------
    def _listener(self, part):
        def on_message(msg):
            if msg.header.frame_id == TAG:
                return
            stamp = ns_from_stamp(msg.header.stamp)
            replayed = self._replayed.setdefault(part, OrderedDict())
            if stamp in replayed:
                return  # our own replay coming back
            self.last[part] = msg
            replayed[stamp] = None
            while len(replayed) > 10_000:
                replayed.popitem(last=False)
            if not self._listening:
                self._listening = True
                for other, msg_type, topic in (('control', JointState, topics.CONTROL),
                                               ('reward', JointState, topics.REWARD),
                                               ('image', Image, topics.IMAGE),
                                               ('latent', Image, topics.LATENT)):
                    self.create_subscription(msg_type, topic, self._listener(other),
                                             LOCKSTEP_QOS)
            self.pubs[part].publish(msg)  # a duplicate, right behind the real one
            self._count(f'{part} duplicate')
        return on_message

    def _now(self) -> tuple[int, int, int]:
        """(stamp ns, episode, step) of the last real status (0s before the first)."""
        status = self.last.get('status')
        if status is None:
            return PERIOD_NS, 0, 0
        values = values_of(status)
        return (ns_from_stamp(status.header.stamp), int(values.get('episode', 0)),
                int(values.get('step', 0)))

    def _stale(self, stamp: int) -> int | None:
        # A step before the current one (None at step 0 of the run: there is none). Never
        # the current stamp: a well-formed part for it could beat the real one to the agent.
        back = PERIOD_NS * int(self.rng.integers(1, 40))
        return stamp - back if stamp >= back else None

    def _future(self, stamp: int) -> int:
        # One stamp per message, never on the grid: two well-formed parts never share one.
        self._offgrid += 1
        return stamp + PERIOD_NS * int(self.rng.integers(1, 4)) + 7 + 2 * self._offgrid

    def _count(self, kind: str) -> None:
        self.sent[kind] = self.sent.get(kind, 0) + 1

    # -- message makers ---------------------------------------------------------------
    def _joint(self, stamp: int | None, values: dict, names=None) -> JointState | None:
        if stamp is None:
            return None
        msg = named_values(stamp_from_ns(stamp), values, frame_id=TAG)
        if names is not None:
            msg.name = names
        return msg

    def _status_values(self, episode: int, step: int) -> dict:
        values = {f: 0.0 for f in topics.STATUS_FIELDS}
        values.update(step=float(step), episode=float(episode), speed_mps=3.0, throttle=0.4)
        return values

    def _image(self, stamp: int | None, height=H, width=W, encoding='rgb8', data=None,
               step=None) -> Image | None:
        if stamp is None:
            return None
        msg = Image()
        msg.header.stamp = stamp_from_ns(stamp)
        msg.header.frame_id = TAG
        msg.height, msg.width, msg.encoding = height, width, encoding
        msg.step = width * 3 if step is None else step
        frame = self.frames[self._tick_n % len(self.frames)]
        msg.data = frame[:height * width * 3] if data is None else data
        return msg

    def _latent(self, stamp: int | None, values=None, encoding='32FC1', data=None,
                bigendian=0) -> Image | None:
        if stamp is None:
            return None
        values = self.rng.normal(size=Z).astype('<f4') if values is None else values
        msg = Image()
        msg.header.stamp = stamp_from_ns(stamp)
        msg.header.frame_id = TAG
        msg.height, msg.width, msg.encoding = 1, values.size, encoding
        msg.step, msg.is_bigendian = 4 * values.size, bigendian
        msg.data = values.tobytes() if data is None else data
        return msg

    def make(self, kind: str):
        """(part, message) of one fuzz kind, stamped from the graph's current step.

        The message is None when the kind has no stamp yet (stale before the second step).
        """
        now, episode, step = self._now()
        part = kind.split()[0]
        ok_control = {'steer': 0.1, 'throttle': 0.5}
        if kind == 'control missing':
            return part, self._joint(now, {'steer': 0.0})
        if kind == 'control nan':
            return part, self._joint(now, {'steer': math.nan, 'throttle': 0.5})
        if kind == 'control inf':
            return part, self._joint(now, {'steer': 0.0, 'throttle': math.inf})
        if kind == 'control range':
            return part, self._joint(now, {'steer': -4.0, 'throttle': 7.0})
        if kind == 'control uneven':
            return part, self._joint(now, ok_control, names=['steer', 'throttle', 'brake'])
        if kind == 'control stale':
            return part, self._joint(self._stale(now), ok_control)
        if kind == 'control future':
            return part, self._joint(self._future(now), ok_control)
        status = self._status_values(episode, step + 1)
        if kind == 'status missing episode':  # the KeyError of the issue
            return part, self._joint(now, {k: v for k, v in status.items() if k != 'episode'})
        if kind == 'status nan':
            return part, self._joint(now, {**status, 'd': math.nan, 'speed_mps': math.inf})
        if kind == 'status range':
            return part, self._joint(now, {**status, 'step': -3.0, 'eval': 0.5})
        if kind == 'status uneven':
            msg = self._joint(now, status)
            msg.position = list(msg.position)[:-2]
            return part, msg
        if kind == 'status stale':
            return part, self._joint(self._stale(now), self._status_values(episode,
                                                                           max(step - 1, 0)))
        if kind == 'status future':
            return part, self._joint(self._future(now), status)
        if kind == 'status other episode':
            return part, self._joint(self._stale(now), self._status_values(episode + 1, 0))
        reward = {'reward': 1.0, 'done': 0.0, 'truncated': 0.0, 'episode': float(episode),
                  'step': float(step)}
        if kind == 'reward missing':
            return part, self._joint(now, {k: v for k, v in reward.items() if k != 'reward'})
        if kind == 'reward nan':
            return part, self._joint(now, {**reward, 'reward': math.nan})
        if kind == 'reward range':
            return part, self._joint(now, {**reward, 'done': 0.0, 'truncated': 1.0})
        if kind == 'reward uneven':
            msg = self._joint(now, reward)
            msg.position = list(msg.position) + [1.0]
            return part, msg
        if kind == 'reward stale':
            return part, self._joint(self._stale(now), reward)
        if kind == 'reward other episode':
            return part, self._joint(self._future(now), {**reward, 'episode': episode + 5.0})
        if kind == 'image size':
            return part, self._image(now, height=H // 2)
        if kind == 'image encoding':
            return part, self._image(now, encoding=('bgr8', 'mono8')[self._tick_n % 2])
        if kind == 'image truncated':
            return part, self._image(now, data=self.frames[0][:H * W * 3 - 5])
        if kind == 'image step':
            return part, self._image(now, step=W * 3 + 4)
        if kind == 'image stale':
            return part, self._image(self._stale(now))
        if kind == 'image future':
            return part, self._image(self._future(now))
        if kind == 'latent size':
            return part, self._latent(now, values=np.zeros(Z - 1, '<f4'))
        if kind == 'latent encoding':
            return part, self._latent(now, encoding='32FC3')
        if kind == 'latent truncated':
            return part, self._latent(now, data=np.zeros(Z, '<f4').tobytes()[:-3])
        if kind == 'latent nan':
            return part, self._latent(now, values=np.full(Z, np.nan, '<f4'))
        if kind == 'latent bigendian':
            return part, self._latent(now, bigendian=1)
        if kind == 'latent stale':
            return part, self._latent(self._stale(now))
        if kind == 'latent future':
            return part, self._latent(self._future(now))
        raise ValueError(f'unknown fuzz kind {kind!r}')

    def _tick(self) -> None:
        kind = KINDS[self._tick_n % len(KINDS)]
        self._tick_n += 1
        if kind in STALE_KINDS and 'status' not in self.last:
            return
        part, msg = self.make(kind)
        if msg is None:
            return
        self.pubs[part].publish(msg)
        self._count(kind)


def main(argv=None) -> int:
    """Publish until SIGINT/SIGTERM, then print {kind: count} as JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--rate', type=float, default=300.0, help='fuzz messages per second')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = []
    # Our own handlers: the loop ends between two callbacks, with the context still up
    # (rclpy's handler shut it down under a callback taking a message, which then raised).
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    node = Fuzzer(args.rate, args.seed)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print('fuzzer ready', flush=True)
    try:
        while not stop:
            executor.spin_once(timeout_sec=0.1)
    finally:
        print(json.dumps(node.sent, sort_keys=True), flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
