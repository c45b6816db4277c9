"""The `trav` node: PointCloud2 in, labelled clouds, an occupancy grid and diagnostics out.

The subscription takes raw CDR bytes (no Python message objects on the hot path); a worker
thread runs `trav.CloudProcessor` on the latest waiting cloud (latest wins: a cloud that
arrives while another waits replaces it, counted as skipped), so the executor never blocks.
Every failure of a cloud is logged and reported on /diagnostics, and the next cloud is
processed as usual.
"""

import ctypes
import math
import threading
import time

import rclpy
import rclpy.exceptions
import rclpy.executors
import rclpy.logging
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from sensor_msgs.msg import PointCloud2

import trav

NODE_NAME = "trav"


def keep_freed_memory():
    """Tells glibc's malloc to keep freed memory for reuse (mmap threshold 32 MiB, no trim
    below 1 GiB): each cloud's buffers (the network's workspace, the MB-sized outputs) then
    come back from the heap instead of fresh pages, whose first-touch faults cost more than
    the outputs' encoding on a busy VM (measured: the labelled cloud of an HDL-64 scan
    8-27 ms right after the network without it, 1.0 ms with it). RSS stays at its first
    cloud's peak instead of going up and down. No effect elsewhere than glibc."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 32 << 20)
        libc.mallopt(m_trim_threshold, 1 << 30)
    except (OSError, AttributeError):
        pass


def _desc(text, kind, read_only=True, lo=None, hi=None, step=None, integer=False):
    d = ParameterDescriptor(description=text, type=kind, read_only=read_only)
    if lo is not None:
        if integer:
            d.integer_range = [IntegerRange(from_value=lo, to_value=hi, step=step or 1)]
        else:
            d.floating_point_range = [
                FloatingPointRange(from_value=lo, to_value=hi, step=step or 0.0)
            ]
    return d


class TravNode(Node):
    """The `trav` node (see the repository README, "On a robot with ROS 2")."""

    def __init__(self, **kwargs):
        keep_freed_memory()
        super().__init__(NODE_NAME, **kwargs)
        P = ParameterType
        self.declare_parameter(
            "model",
            "",
            _desc(
                "Model card (.json) or weights (.safetensors / .pth); empty: the int8 model "
                "compiled into trav (no files needed)",
                P.PARAMETER_STRING,
            ),
        )
        self.declare_parameter(
            "engine",
            "int8",
            _desc("int8 (the integer core) or float (the reference network)", P.PARAMETER_STRING),
        )
        self.declare_parameter(
            "isa",
            "auto",
            _desc(
                "Kernels of the int8 convolutions: auto, portable, avx2, avx-vnni, avx512-vnni "
                "(the output bits are the same on each)",
                P.PARAMETER_STRING,
            ),
        )
        self.declare_parameter(
            "threads",
            0,
            _desc("Worker threads of the engine (0: one per core)", P.PARAMETER_INTEGER,
                  lo=0, hi=256, integer=True),
        )
        self.declare_parameter(
            "grid.resolution",
            0.2,
            _desc("Occupancy grid cell edge, metres", P.PARAMETER_DOUBLE, lo=0.01, hi=10.0),
        )
        self.declare_parameter(
            "grid.size",
            460,
            _desc("Occupancy grid side, cells (centred on the sensor or base_frame)",
                  P.PARAMETER_INTEGER, lo=1, hi=4096, integer=True),
        )
        self.declare_parameter(
            "grid.max_z",
            math.inf,
            _desc("Points higher than this (metres) are left out of the grid: overhangs",
                  P.PARAMETER_DOUBLE),
        )
        self.declare_parameter(
            "base_frame",
            "",
            _desc(
                "Frame of ~/output/traversable, ~/output/non_traversable and the grid; empty: "
                "the input cloud's frame. Points move there by sensor_to_base (no tf2)",
                P.PARAMETER_STRING,
            ),
        )
        self.declare_parameter(
            "sensor_to_base",
            [0.0] * 6,
            _desc(
                "Static transform sensor -> base_frame: x, y, z (m), roll, pitch, yaw (rad, "
                "fixed axes as tf2's setRPY)",
                P.PARAMETER_DOUBLE_ARRAY,
            ),
        )
        self.declare_parameter(
            "max_points",
            2_000_000,
            _desc("Clouds with more points are refused with an error (the node's capacity)",
                  P.PARAMETER_INTEGER, lo=1, hi=100_000_000, integer=True),
        )
        self.declare_parameter(
            "publish_only_with_subscribers",
            False,
            _desc(
                "Skip clouds (no inference) while no output topic has a subscriber; each "
                "output is published only to topics with subscribers",
                P.PARAMETER_BOOL,
                read_only=False,
            ),
        )
        g = self.get_parameter
        model = g("model").value or None
        sensor_to_base = list(g("sensor_to_base").value)
        if len(sensor_to_base) != 6:
            raise ValueError(
                f"sensor_to_base needs 6 numbers (x, y, z, roll, pitch, yaw), got {sensor_to_base}"
            )
        threads = g("threads").value or None
        self.proc = trav.CloudProcessor(
            model=model,
            engine=g("engine").value,
            isa=g("isa").value,
            threads=threads,
            grid_resolution=g("grid.resolution").value,
            grid_cells=g("grid.size").value,
            grid_max_z=g("grid.max_z").value,
            max_points=g("max_points").value,
            base_frame=g("base_frame").value or None,
            sensor_to_base=sensor_to_base,
        )
        # The model's own threshold is the default; only a different value is passed on, so
        # a run at the model's threshold takes the same path as `trav infer`.
        self._own_threshold = float(self.proc.threshold)
        self.declare_parameter(
            "threshold",
            self._own_threshold,
            _desc(
                "Probability at or above which a point is traversable (default: the model's); "
                "changeable at run time, takes effect on the next cloud",
                P.PARAMETER_DOUBLE,
                read_only=False,
                lo=0.0,
                hi=1.0,
            ),
        )
        self._threshold = float(g("threshold").value)
        self._only_subscribed = bool(g("publish_only_with_subscribers").value)
        self.add_on_set_parameters_callback(self._on_set)

        self.pub_labeled = self.create_publisher(PointCloud2, "~/output/labeled", 5)
        self.pub_trav = self.create_publisher(PointCloud2, "~/output/traversable", 5)
        self.pub_non = self.create_publisher(PointCloud2, "~/output/non_traversable", 5)
        self.pub_grid = self.create_publisher(OccupancyGrid, "~/output/occupancy_grid", 5)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", QoSProfile(depth=10))
        self.sub = self.create_subscription(
            PointCloud2, "~/input/points", self._on_cloud, qos_profile_sensor_data, raw=True
        )

        self._lock = threading.Condition()
        self._pending = None  # (receive time, CDR bytes): the latest cloud waiting
        self._stop = False
        self.stats = {
            "received": 0,
            "processed": 0,
            "skipped_busy": 0,
            "skipped_no_subscribers": 0,
            "errors": 0,
        }
        self._last = None
        self._last_error = ""
        self._last_scan_time = None
        self._worker = threading.Thread(target=self._work, name="trav-worker", daemon=True)
        self._worker.start()
        self.create_timer(1.0, self._heartbeat)
        self.get_logger().info(
            f"trav: {self.proc.engine} model {self.proc.model_name} at {self.proc.voxel} m, "
            f"threshold {self._threshold:.6g}, kernels {self.proc.isa}; listening on "
            f"{self.sub.topic_name}"
        )

    # -- parameters -------------------------------------------------------------------
    def _on_set(self, params):
        for p in params:
            if p.name == "threshold":
                v = p.value
                if not isinstance(v, (int, float)) or not (0.0 <= float(v) <= 1.0):
                    return SetParametersResult(
                        successful=False,
                        reason=f"threshold must be a number in [0, 1], got {v!r}",
                    )
        for p in params:
            if p.name == "threshold":
                self._threshold = float(p.value)
                self.get_logger().info(f"threshold {self._threshold:.6g} from the next cloud")
            elif p.name == "publish_only_with_subscribers":
                self._only_subscribed = bool(p.value)
        return SetParametersResult(successful=True)

    # -- executor side: never blocks --------------------------------------------------
    def _on_cloud(self, cdr):
        with self._lock:
            self.stats["received"] += 1
            if self._pending is not None:
                self.stats["skipped_busy"] += 1
            self._pending = (time.monotonic(), cdr)
            self._lock.notify()

    def _outputs_wanted(self):
        pubs = (self.pub_labeled, self.pub_trav, self.pub_non, self.pub_grid)
        if not self._only_subscribed:
            return pubs
        return tuple(p for p in pubs if p.get_subscription_count() > 0)

    # -- worker -------------------------------------------------------------------------
    def _work(self):
        while True:
            with self._lock:
                while self._pending is None and not self._stop:
                    self._lock.wait()
                if self._stop:
                    return
                t_rx, cdr = self._pending
                self._pending = None
            self._one(t_rx, cdr)

    def _one(self, t_rx, cdr):
        wanted = self._outputs_wanted()
        if not wanted:
            with self._lock:
                self.stats["skipped_no_subscribers"] += 1
            return
        t = self._threshold
        threshold = None if t == self._own_threshold else t
        t0 = time.perf_counter()
        try:
            o = self.proc.process(cdr, threshold)
        except Exception as e:  # a bad cloud: report it, keep going
            with self._lock:
                self.stats["errors"] += 1
                self._last_error = str(e)
            self.get_logger().error(f"cloud refused: {e}")
            self._publish_diag(DiagnosticStatus.ERROR, f"cloud refused: {e}", None)
            return
        t1 = time.perf_counter()
        each = {}
        for pub, key in (
            (self.pub_labeled, "labeled"),
            (self.pub_trav, "traversable"),
            (self.pub_non, "non_traversable"),
            (self.pub_grid, "grid"),
        ):
            if pub in wanted:
                ta = time.perf_counter()
                pub.publish(o[key])
                each[key] = (time.perf_counter() - ta) * 1e3
        t2 = time.perf_counter()
        o["publish_each_ms"] = each
        o["process_ms"] = (t1 - t0) * 1e3
        o["publish_ms"] = (t2 - t1) * 1e3
        o["latency_ms"] = (time.monotonic() - t_rx) * 1e3
        o["threshold"] = t
        with self._lock:
            self.stats["processed"] += 1
            self._last = o
            self._last_scan_time = time.monotonic()
        self._publish_diag(DiagnosticStatus.OK, "cloud processed", o)

    # -- diagnostics --------------------------------------------------------------------
    def _publish_diag(self, level, message, o):
        with self._lock:
            stats = dict(self.stats)
            last_error = self._last_error
        values = [
            ("model", self.proc.model_name),
            ("engine", self.proc.engine),
            ("kernel path", str(self.proc.isa)),
            ("voxel size m", f"{self.proc.voxel}"),
            ("threshold", f"{self._threshold:.6g}"),
            ("scans received", stats["received"]),
            ("scans processed", stats["processed"]),
            ("scans skipped while busy", stats["skipped_busy"]),
            ("scans skipped, no subscribers", stats["skipped_no_subscribers"]),
            ("scans refused", stats["errors"]),
            ("last error", last_error),
        ]
        if o is not None:
            values += [
                ("stamp", f"{o['sec']}.{o['nanosec']:09d}"),
                ("frame", o["frame_id"]),
                ("points in", o["points"]),
                ("points kept", o["kept"]),
                ("points traversable", o["traversable_points"]),
                ("dropped non-finite", o["dropped_non_finite"]),
                ("dropped no return", o["dropped_no_return"]),
                ("dropped outside crop", o["dropped_outside_crop"]),
                ("voxels", o["voxels"]),
                ("grid known cells", o["known_cells"]),
                ("decode ms", f"{o['decode_ms']:.3f}"),
                ("network ms", f"{o['infer_ms']:.3f}"),
                ("encode ms", f"{o['encode_ms']:.3f}"),
                ("processing ms", f"{o['process_ms']:.3f}"),
                ("publish ms", f"{o['publish_ms']:.3f}"),
                ("publish ms by output", " ".join(
                    f"{k} {v:.3f}" for k, v in o["publish_each_ms"].items())),
                ("receive to published ms", f"{o['latency_ms']:.3f}"),
            ]
        st = DiagnosticStatus(
            level=level,
            name=f"{self.get_fully_qualified_name()}: traversability",
            message=message,
            hardware_id="",
            values=[KeyValue(key=k, value=str(v)) for k, v in values],
        )
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)

    def _heartbeat(self):
        with self._lock:
            last = self._last_scan_time
        if last is None or time.monotonic() - last > 1.0:
            what = "no cloud received yet" if last is None else (
                f"no cloud for {time.monotonic() - last:.1f} s")
            self._publish_diag(DiagnosticStatus.WARN, what, None)

    def stop(self):
        with self._lock:
            self._stop = True
            self._lock.notify()
        self._worker.join(timeout=30)


def main(args=None):
    rclpy.init(args=args)
    node = None
    status = 0
    try:
        node = TravNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    except (rclpy.exceptions.InvalidParameterValueException, ValueError, RuntimeError) as e:
        # A bad launch parameter or model: the reason, not a traceback.
        rclpy.logging.get_logger(NODE_NAME).fatal(f"cannot start: {e}")
        status = 2
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return status
