"""Print the fully qualified names of the nodes on this ROS domain (`ros2 node list`'s stand-in).

`python -m curla_sim.ros.probe [WAIT_S]`: discovery runs for WAIT_S seconds (default 1.5).
"""

import sys
import time

import rclpy


def main(argv=None) -> None:
    """Print one fully qualified node name ('/w1/curla_sim') per line after the wait."""
    argv = sys.argv[1:] if argv is None else argv
    wait_s = float(argv[0]) if argv else 1.5
    rclpy.init(args=[])
    node = rclpy.create_node('curla_probe')
    try:
        time.sleep(wait_s)
        names = sorted({f'{ns.rstrip("/")}/{name}' for name, ns in
                        node.get_node_names_and_namespaces() if name != 'curla_probe'})
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print('\n'.join(names))


if __name__ == '__main__':
    main()
