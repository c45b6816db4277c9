"""`trav-ros`: the node (`trav-ros [--ros-args ...]`) or the bag player (`trav-ros play ...`)."""

import os
import sys
from pathlib import Path

PROFILE = Path(__file__).with_name("fastdds.xml")


def use_profile():
    """The bundled Fast DDS profile unless the user gave one (before rclpy starts)."""
    if not (os.environ.get("FASTDDS_DEFAULT_PROFILES_FILE")
            or os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE")):
        os.environ["FASTDDS_DEFAULT_PROFILES_FILE"] = str(PROFILE)


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "profile":
        print(PROFILE)
        return 0
    use_profile()
    if argv and argv[0] == "play":
        from trav_ros import play

        return play.main(argv[1:])
    if argv and argv[0] in ("-h", "--help"):
        print(
            "usage: trav-ros [--ros-args -r ~/input/points:=TOPIC -p NAME:=VALUE "
            "--params-file FILE]\n"
            "       trav-ros play BAG.mcap --topic TOPIC [--rate R] [--as TOPIC] [--loop]\n"
            "       trav-ros profile   (path of the Fast DDS profile for large clouds)\n\n"
            "Starts the ROS 2 node `trav`: ~/input/points (sensor_msgs/PointCloud2) in;\n"
            "~/output/labeled, ~/output/traversable, ~/output/non_traversable,\n"
            "~/output/occupancy_grid and /diagnostics out."
        )
        return 0
    from trav_ros import node

    return node.main(["trav-ros"] + list(argv))


if __name__ == "__main__":
    sys.exit(main())
