"""The trav ROS 2 node (`trav-ros`) and bag player (`trav-ros play`).

The node is a thin rclpy layer: it hands each PointCloud2 as the CDR bytes the middleware
carries to `trav.CloudProcessor` (the Rust code `trav infer BAG` runs) and publishes the CDR
bytes it returns, so the outputs equal the CLI's bit for bit.
"""

__version__ = "0.1.0"
