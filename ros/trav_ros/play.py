"""`trav-ros play BAG.mcap --topic T [--rate R]`: a recorded bag's clouds on a topic.

No rosbag2 wheel exists, so this reads the bag with trav's MCAP reader and publishes each
PointCloud2 of `--topic` as its recorded CDR bytes, spaced as recorded (log times) divided
by `--rate`. A bag cut off mid-recording plays up to its last complete message and says
where it ends.

The clouds go out best-effort (sensor QoS, as a driver publishes them). Discovery is two
one-sided matches: the publisher can count a subscriber before that subscriber has matched
the publisher, and a best-effort reader drops what comes from a writer it has not matched.
So once a subscriber is counted the player waits `--settle` seconds more before the first
message; without it the first clouds of a short bag are lost on a loaded machine.
"""

import argparse
import sys
import time

import rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

import trav


def parse(argv):
    ap = argparse.ArgumentParser(prog="trav-ros play", description=__doc__.split("\n")[0])
    ap.add_argument("bag", help="ROS 2 bag (.mcap)")
    ap.add_argument("--topic", required=True, help="the sensor_msgs/msg/PointCloud2 topic to play")
    ap.add_argument("--rate", type=float, default=1.0, help="speed factor (2: twice as fast)")
    ap.add_argument("--as", dest="out", default=None, help="publish on this topic (default: --topic)")
    ap.add_argument("--wait", type=float, default=1.0,
                    help="seconds to wait for subscribers before the first message")
    ap.add_argument("--settle", type=float, default=0.5,
                    help="seconds between the first subscriber matched and the first message")
    ap.add_argument("--loop", action="store_true", help="play again from the start at the end")
    a = ap.parse_args(argv)
    if not a.rate > 0:
        ap.error("--rate must be positive")
    if not a.settle >= 0:
        ap.error("--settle must be >= 0")
    return a


def play(node, pub, a):
    """Publishes the bag once; returns (messages, cut or None)."""
    n = 0
    reader = trav.BagReader(a.bag, a.topic)
    t_bag0 = t_wall0 = None
    for log_time, _publish_time, cdr in reader:
        if t_bag0 is None:
            t_bag0, t_wall0 = log_time, time.monotonic()
        due = t_wall0 + (log_time - t_bag0) / 1e9 / a.rate
        delay = due - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        pub.publish(cdr)
        n += 1
    return n, reader.cut


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    ros_args = rclpy.utilities.remove_ros_args(["trav-ros"] + list(argv))[1:]
    a = parse(ros_args)
    rclpy.init(args=["trav-ros"] + list(argv))
    node = Node("trav_play")
    pub = node.create_publisher(PointCloud2, a.out or a.topic, qos_profile_sensor_data)
    deadline = time.monotonic() + a.wait
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    if pub.get_subscription_count() > 0:
        time.sleep(a.settle)
    status = 0
    try:
        while True:
            n, cut = play(node, pub, a)
            log = node.get_logger()
            if n == 0:
                log.error(f"{a.bag}: no message on {a.topic}" + (f" ({cut})" if cut else ""))
                status = 1
                break
            log.info(f"{a.bag}: played {n} clouds of {a.topic} on {pub.topic_name}")
            if cut:
                log.warn(f"{a.bag}: {cut}")
            if not a.loop:
                break
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status
