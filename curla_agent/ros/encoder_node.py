"""Encoder node: camera image_k in, latent mean_k out with the same stamp (lockstep).

Parameters: `EncoderParams` (curla_agent.vae.encoder).
Malformed images, and a second image with a stamp already encoded, are dropped with a
throttled warning and counted (logged at exit); nothing is published for them. The
parameters are fixed once the encoder is loaded: setting one is refused with the reason.
Run: `python -m curla_agent.ros.encoder_node --ros-args -p target:=rgb`.
"""

from dataclasses import fields

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import Image

from curla_agent.ros.latent_msgs import (
    ImageMessageError,
    image_to_array,
    latent_msg,
)
from curla_agent.vae.encoder import EncoderParams
from curla_sim.ros import topics
from curla_sim.ros.common import (
    exit_logger,
    lean_publisher,
    lean_subscription,
    ns_from_stamp,
    run_node,
    worker_prefix,
)
from curla_sim.ros.drops import DropCounter, RecentStamps, warn_drop
from curla_sim.ros.params import config_from_node

FIXED_PARAMS = tuple(f.name for f in fields(EncoderParams))
"""All of them: the encoder is loaded once."""


class EncoderNode(Node):
    """Subscribes topics.IMAGE (rgb8), publishes topics.LATENT (32FC1 1 x z_dim)."""

    def __init__(self, **kwargs):
        super().__init__('curla_encoder', **kwargs)
        self.params = config_from_node(self, EncoderParams)
        self.encoder = self.params.load()
        self.drops = DropCounter()
        self._encoded = RecentStamps()
        ns = worker_prefix(self)
        image, latent = topics.scoped(topics.IMAGE, ns), topics.scoped(topics.LATENT, ns)
        self._pub = lean_publisher(self, Image, latent)
        self._sub = lean_subscription(self, Image, image, self._on_image)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.get_logger().info(f'encoding {image} -> {latent} '
                               f'({self.encoder.cfg.target.value}, z={self.encoder.z_dim}, '
                               f'{self.encoder.backend.value})')

    @property
    def dropped(self) -> int:
        """Images dropped so far, for any reason (`drops` has them per reason)."""
        return self.drops.total

    def _on_image(self, msg: Image) -> None:
        try:
            image = image_to_array(msg, self.encoder.shape)
        except ImageMessageError as exc:
            warn_drop(self.get_logger(), self.drops, f'image {exc.reason}', str(exc))
            return
        stamp_ns = ns_from_stamp(msg.header.stamp)
        if stamp_ns in self._encoded:
            # The sim publishes one image per stamp: the first one was encoded already.
            warn_drop(self.get_logger(), self.drops, 'image duplicate',
                      f'stamp {stamp_ns} ns was encoded already')
            return
        self._encoded.add(stamp_ns)
        self._pub.publish(latent_msg(self.encoder(image), msg.header))

    def _on_set_parameters(self, params) -> SetParametersResult:
        fixed = [p.name for p in params if p.name in FIXED_PARAMS]
        if fixed:
            return SetParametersResult(successful=False, reason=(
                f'{", ".join(fixed)}: fixed once the encoder is loaded; restart the node '
                'to change it'))
        return SetParametersResult(successful=True)

    def destroy_node(self):
        """Log what was dropped with the node."""
        exit_logger(self).info(self.drops.summary())
        return super().destroy_node()


def main(args=None) -> None:
    """Entry point: `python -m curla_agent.ros.encoder_node`."""
    run_node(EncoderNode, args)


if __name__ == '__main__':
    main()
