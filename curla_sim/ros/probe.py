"""Print the names of the nodes visible on this ROS domain (a stand-in for `ros2 node list`).

`python -m curla_sim.ros.probe [WAIT_S]`: discovery runs for WAIT_S seconds (default 1.5).
"""

import sys
import time

import rclpy


def main(argv=None) -> None:
    """Print one node name per line after the discovery wait."""
    argv = sys.argv[1:] if argv is None else argv
    wait_s = float(argv[0]) if argv else 1.5
    rclpy.init(args=[])
    node = rclpy.create_node('curla_probe')
    try:
        time.sleep(wait_s)
        names = sorted({n for n in node.get_node_names() if n != 'curla_probe'})
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    print('\n'.join(names))


if __name__ == '__main__':
    main()
