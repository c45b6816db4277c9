"""The `trav` node against the real middleware (rclpy + Fast DDS from the PyPI wheels).

The node runs as its own process (`trav-ros --ros-args -r ~/input/points:=/trav_test/points
...`); this test is a separate participant that publishes the bundled KITTI, RELLIS-3D and
Ouster scans in several PointCloud2 layouts and the bad inputs of issue 25, and checks:
~/output/labeled equals `trav infer` on the same points bit for bit, the other outputs agree
with it, every bad input leaves the node alive and the next cloud right, a parameter change
takes effect on the next cloud, latest-wins skipping is counted.

Discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on a domain of
its own (ROS_DOMAIN_ID from the process id), so parallel runs do not see each other.
"""

import os

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(100 + os.getpid() % 100))
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
# Whole clouds over best-effort QoS need the shared-memory segment of trav-ros's profile in
# the publishing process (this one, for the clouds it sends).
from trav_ros.cli import PROFILE  # noqa: E402

os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(PROFILE))

import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import PointCloud2, PointField

import trav

REPO = Path(__file__).resolve().parents[2]
KITTI = REPO / "data/semantickitti/sequences/00/velodyne/000000.bin"
RELLIS = REPO / "data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"
OUSTER = REPO / "data/ouster/os1-64_frame0.bin"
IN = "/trav_test/points"
CROP = 12000
MAX_POINTS = 70000
TIMEOUT = 60.0


def cli(*args):
    if os.environ.get("TRAV_BIN"):
        cmd = [os.environ["TRAV_BIN"]]
    else:
        cmd = ["cargo", "run", "-q", "--release", "-p", "trav-host", "--bin", "trav", "--"]
    r = subprocess.run(cmd + [str(a) for a in args], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout


def rows(path, n=None):
    a = np.fromfile(path, dtype="<f4").reshape(-1, 4)
    return (a if n is None else a[:n]).copy()


def reference(tmp_path, pts, name, *extra):
    """`trav infer` on the points (a .bin of x, y, z, 0): its probabilities."""
    f = tmp_path / f"{name}.bin"
    np.column_stack([pts[:, :3], np.zeros(len(pts), "<f4")]).astype("<f4").tofile(f)
    cli("infer", f, "--out", tmp_path / name, *extra)
    return np.load(tmp_path / f"{name}.npy")


F32, F64, U16 = PointField.FLOAT32, PointField.FLOAT64, PointField.UINT16


def cloud(pts, stamp, layout="plain", frame="velodyne"):
    """A PointCloud2 of `pts` ((N, >= 3)) in one of the layouts robots send."""
    n = len(pts)
    m = PointCloud2()
    m.header.stamp.sec = stamp
    m.header.frame_id = frame
    m.is_dense = False
    if layout == "plain":  # KITTI / Velodyne driver: x, y, z, intensity float32 LE
        dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")])
        fields = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("intensity", 12, F32)]
        m.height, m.width, big, pad = 1, n, False, 0
    elif layout == "big_endian":  # big-endian data, padded records
        dt = np.dtype({"names": ["x", "y", "z"], "formats": [">f4"] * 3,
                       "offsets": [0, 4, 8], "itemsize": 20})
        fields = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)]
        m.height, m.width, big, pad = 1, n, True, 0
    elif layout == "organised":  # Ouster driver: rows, ring, padded rows, is_dense false
        dt = np.dtype({"names": ["x", "y", "z", "ring"], "formats": ["<f4", "<f4", "<f4", "<u2"],
                       "offsets": [0, 4, 8, 16], "itemsize": 32})
        fields = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32), ("ring", 16, U16)]
        h = 4 if n % 4 == 0 else 1
        m.height, m.width, big, pad = h, n // h, False, 8
    elif layout == "float64":
        dt = np.dtype([("x", "<f8"), ("y", "<f8"), ("z", "<f8")])
        fields = [("x", 0, F64), ("y", 8, F64), ("z", 16, F64)]
        m.height, m.width, big, pad = 1, n, False, 0
    else:
        raise ValueError(layout)
    rec = np.zeros(n, dtype=dt)
    for i, name in enumerate("xyz"):
        rec[name] = pts[:, i]
    m.fields = [PointField(name=a, offset=o, datatype=d, count=1) for a, o, d in fields]
    m.is_bigendian = big
    m.point_step = dt.itemsize
    m.row_step = m.width * dt.itemsize + pad
    raw = rec.tobytes()
    if pad:
        step = m.width * dt.itemsize
        raw = b"".join(raw[r * step:(r + 1) * step] + b"\xab" * pad for r in range(m.height))
    m.data = raw
    return m


def field(msg, name):
    """A field of a deserialised PointCloud2 as a native array, one value per record."""
    f = next(f for f in msg.fields if f.name == name)
    kind = {PointField.FLOAT32: "f4", PointField.UINT8: "u1", PointField.FLOAT64: "f8"}[f.datatype]
    dt = np.dtype(("<" if not msg.is_bigendian else ">") + kind)
    buf = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    out = []
    for r in range(msg.height):
        row = buf[r * msg.row_step: r * msg.row_step + msg.width * msg.point_step]
        rec = row.reshape(msg.width, msg.point_step)[:, f.offset:f.offset + dt.itemsize]
        out.append(rec.copy().view(dt).reshape(-1))
    return np.concatenate(out).astype(dt.newbyteorder("="))


class Participant:
    """This test's participant: publishes clouds, collects the node's outputs."""

    def __init__(self):
        rclpy.init()
        self.node = rclpy.create_node("trav_tester")
        self.pub = self.node.create_publisher(PointCloud2, IN, qos_profile_sensor_data)
        self.lock = threading.Condition()
        self.out = {"labeled": {}, "traversable": {}, "non_traversable": {}, "grid": {}}
        self.diags = []
        for key, topic, kind in (
            ("labeled", "/trav/output/labeled", PointCloud2),
            ("traversable", "/trav/output/traversable", PointCloud2),
            ("non_traversable", "/trav/output/non_traversable", PointCloud2),
            ("grid", "/trav/output/occupancy_grid", OccupancyGrid),
        ):
            self.node.create_subscription(
                kind, topic, lambda raw, key=key, kind=kind: self._got(key, kind, raw), 5, raw=True)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._diag, 50)
        self.params = self.node.create_client(SetParameters, "/trav/set_parameters")
        self.ex = SingleThreadedExecutor()
        self.ex.add_node(self.node)
        self.spin = threading.Thread(target=self.ex.spin, daemon=True)
        self.spin.start()

    def _got(self, key, kind, raw):
        msg = deserialize_message(raw, kind)
        with self.lock:
            self.out[key][msg.header.stamp.sec] = (msg, raw)
            self.lock.notify_all()

    def _diag(self, msg):
        with self.lock:
            for s in msg.status:
                level = s.level[0] if isinstance(s.level, bytes) else int(s.level)
                self.diags.append((level, s.message, {kv.key: kv.value for kv in s.values}))
            self.lock.notify_all()

    def wait(self, pred, what, timeout=TIMEOUT):
        end = time.monotonic() + timeout
        with self.lock:
            while not pred():
                left = end - time.monotonic()
                assert left > 0, f"timed out waiting for {what}"
                self.lock.wait(left)

    def connected(self):
        end = time.monotonic() + TIMEOUT
        while time.monotonic() < end:
            n = self.node.count_publishers("/trav/output/labeled")
            if self.pub.get_subscription_count() > 0 and n > 0 and self.params.service_is_ready():
                return
            time.sleep(0.1)
        raise AssertionError("the node did not come up")

    def send(self, msg):
        """Publishes until the node has taken it (best-effort QoS: a retry if lost)."""
        self.pub.publish(msg)

    def roundtrip(self, msg):
        stamp = msg.header.stamp.sec
        for _ in range(3):
            self.send(msg)
            try:
                self.wait(lambda: stamp in self.out["labeled"] and stamp in self.out["grid"]
                          and stamp in self.out["traversable"]
                          and stamp in self.out["non_traversable"],
                          f"outputs of cloud {stamp}", timeout=20)
                break
            except AssertionError:
                continue
        else:
            raise AssertionError(f"no outputs for cloud {stamp}")
        with self.lock:
            return {k: v[stamp] for k, v in self.out.items()}

    def refused(self, msg):
        """Sends a bad cloud; waits for the ERROR diagnostics; returns its message."""
        with self.lock:
            n0 = sum(1 for d in self.diags if d[0] == 2)
        for _ in range(3):
            self.send(msg)
            try:
                self.wait(lambda: sum(1 for d in self.diags if d[0] == 2) > n0,
                          "an error diagnostic", timeout=15)
                break
            except AssertionError:
                continue
        else:
            raise AssertionError("no error diagnostic")
        with self.lock:
            return [d for d in self.diags if d[0] == 2][-1]

    def set_threshold(self, value):
        req = SetParameters.Request()
        req.parameters = [Parameter(name="threshold", value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))]
        fut = self.params.call_async(req)
        end = time.monotonic() + TIMEOUT
        while not fut.done():
            assert time.monotonic() < end, "set_parameters timed out"
            time.sleep(0.05)
        return fut.result().results[0]

    def close(self):
        self.ex.shutdown()
        self.spin.join(timeout=10)
        self.node.destroy_node()
        rclpy.shutdown()


@pytest.fixture(scope="module")
def node():
    exe = Path(sys.executable).parent / "trav-ros"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "trav_ros.cli"]
    proc = subprocess.Popen(
        cmd + ["--ros-args", "-r", f"~/input/points:={IN}", "-p", f"max_points:={MAX_POINTS}",
               "-p", "threads:=2"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    t = Participant()
    try:
        t.connected()
        yield proc, t
    finally:
        t.close()
        proc.terminate()
        try:
            out, _ = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, _ = proc.communicate()
        print(out)


def check(t, o, pts, ref, threshold=None):
    """The outputs of one cloud against `trav infer`'s probabilities `ref`."""
    lab, _ = o["labeled"]
    assert lab.width * lab.height == len(pts)
    probs = field(lab, "traversability").astype("<f4")
    labels = field(lab, "label")
    assert probs.tobytes() == ref.astype("<f4").tobytes(), "labeled != trav infer"
    assert np.array_equal(labels == 255, np.isnan(ref))
    x = field(lab, "x")
    assert np.array_equal(x.astype("<f4").view("<u4"), pts[:, 0].astype("<f4").view("<u4"))
    tr, _ = o["traversable"]
    nt, _ = o["non_traversable"]
    assert tr.width == int((labels == 1).sum()) and nt.width == int((labels == 0).sum())
    assert tr.header.frame_id == lab.header.frame_id == o["grid"][0].header.frame_id
    # The grid is trav's occupancy grid of those points and labels.
    g, _ = o["grid"]
    want = trav.occupancy_grid(pts[:, :3].astype("<f4"), probs, labels)
    assert np.array_equal(np.asarray(g.data, dtype=np.int8), want.reshape(-1))
    assert (g.info.width, g.info.height) == (460, 460) and abs(g.info.resolution - 0.2) < 1e-7


def test_outputs_equal_trav_infer_for_every_layout(node, tmp_path):
    proc, t = node
    stamp = 1000
    for path, layouts in ((KITTI, ("plain", "big_endian")), (RELLIS, ("organised", "float64"))):
        pts = rows(path, CROP)
        ref = reference(tmp_path, pts, path.stem)
        for layout in layouts:
            stamp += 1
            o = t.roundtrip(cloud(pts, stamp, layout))
            check(t, o, pts, ref)
            assert o["labeled"][0].header.frame_id == "velodyne"
    # A whole Ouster frame: 65,536 slots, most of them (0, 0, 0) "no return".
    pts = rows(OUSTER)
    ref = reference(tmp_path, pts, "ouster")
    stamp += 1
    o = t.roundtrip(cloud(pts, stamp, "organised"))
    check(t, o, pts, ref)
    def ok():
        return [d for d in t.diags if d[0] == 0 and d[2].get("stamp", "").startswith(f"{stamp}.")]

    t.wait(lambda: ok(), "a diagnostic per cloud", timeout=10)
    d = ok()[-1][2]
    assert int(d["points in"]) == len(pts)
    assert int(d["dropped no return"]) > 40000
    assert int(d["points kept"]) == int(np.isfinite(ref).sum())
    assert d["kernel path"] and d["model"] and float(d["processing ms"]) > 0
    assert proc.poll() is None


def bad_clouds():
    good = rows(KITTI, 1000)
    yield "empty", cloud(good[:0], 0), "holds no points"
    nan = good.copy()
    nan[:, :3] = np.nan
    yield "all NaN", cloud(nan, 0), "no finite point"
    m = cloud(good, 0)
    m.fields = [f for f in m.fields if f.name != "z"]
    yield "no z field", m, "no field `z`"
    m = cloud(good, 0)
    m.data = bytes(m.data)[: len(m.data) // 2]
    yield "data short of row_step * height", m, "data holds"
    yield "over capacity", cloud(np.zeros((MAX_POINTS + 1, 4), "<f4"), 0), "capacity"
    m = cloud(good, 0)
    m.fields[0].datatype = 42
    yield "unknown datatype", m, "unknown datatype"
    m = cloud(good, 0)
    m.fields[2].offset = 1000
    yield "field outside the record", m, "does not fit"


def test_bad_input_never_stops_the_node(node, tmp_path):
    proc, t = node
    pts = rows(RELLIS, CROP)
    ref = reference(tmp_path, pts, "good")
    stamp = 2000
    for what, msg, error in bad_clouds():
        stamp += 1
        msg.header.stamp.sec = stamp
        level, message, d = t.refused(msg)
        assert error in message and error in d["last error"], (what, message)
        assert proc.poll() is None, f"the node died on {what}"
        stamp += 1
        check(t, t.roundtrip(cloud(pts, stamp)), pts, ref)


def test_threshold_change_takes_effect_on_the_next_cloud(node, tmp_path):
    _, t = node
    pts = rows(KITTI, CROP)
    ref = reference(tmp_path, pts, "t03", "--threshold", "0.3")
    r = t.set_threshold(1.5)
    assert not r.successful and r.reason, "out of [0, 1] is rejected with a reason"
    r = t.set_threshold(0.3)
    assert r.successful
    o = t.roundtrip(cloud(pts, 3001))
    check(t, o, pts, ref)
    labels = field(o["labeled"][0], "label")
    base = reference(tmp_path, pts, "t_default")
    # --threshold 0.3 labels more points traversable than the model's own 0.63.
    assert (labels == 1).sum() > ((base >= 0.63) & ~np.isnan(base)).sum()
    t.set_threshold(float(trav.CloudProcessor().threshold))


def test_latest_wins_while_busy(node):
    _, t = node
    pts = rows(KITTI, 30000)
    msgs = [cloud(pts, 4000 + i) for i in range(6)]
    for m in msgs:
        t.send(m)
    last = msgs[-1].header.stamp.sec
    t.wait(lambda: last in t.out["labeled"], "the last cloud of a burst")
    t.wait(lambda: any(int(d[2].get("scans skipped while busy", 0)) > 0 for d in t.diags),
           "a skipped count")
    with t.lock:
        done = [s for s in range(4000, 4006) if s in t.out["labeled"]]
    assert len(done) < 6, "a burst faster than the node is thinned, not queued"


def test_publish_only_with_subscribers(node):
    """`publish_only_with_subscribers:=true`: while no output has a subscriber, clouds are
    skipped without inference (counted); with one subscriber (the grid), only that output is
    published. A second node, in namespace /quiet, so the module's node keeps its own."""
    _, t = node
    src = "/quiet_test/points"
    exe = Path(sys.executable).parent / "trav-ros"
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "trav_ros.cli"]
    proc = subprocess.Popen(
        cmd + ["--ros-args", "-r", "__ns:=/quiet", "-r", f"~/input/points:={src}",
               "-p", "publish_only_with_subscribers:=true", "-p", "threads:=2"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    n = rclpy.create_node("trav_quiet_tester")
    pub = n.create_publisher(PointCloud2, src, qos_profile_sensor_data)
    cond = threading.Condition()
    diags, grids = [], {}

    def on_diag(msg):
        with cond:
            for s in msg.status:
                if s.name.startswith("/quiet/trav:"):
                    diags.append({kv.key: kv.value for kv in s.values})
            cond.notify_all()

    def on_grid(msg):
        with cond:
            grids[msg.header.stamp.sec] = msg
            cond.notify_all()

    def wait(pred, what, timeout=20.0):
        end = time.monotonic() + timeout
        with cond:
            while not pred():
                left = end - time.monotonic()
                if left <= 0:
                    return False
                cond.wait(left)
        return True

    n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    t.ex.add_node(n)
    pts = rows(KITTI, 20000)
    try:
        end = time.monotonic() + TIMEOUT
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < end, "the /quiet node did not come up"
            time.sleep(0.1)
        skipped = lambda: any(int(d.get("scans skipped, no subscribers", 0)) > 0 for d in diags)
        for i in range(5):
            pub.publish(cloud(pts, 6000 + i))
            if wait(skipped, "a cloud skipped for want of subscribers", timeout=5):
                break
        assert skipped(), "no cloud was skipped while nothing subscribed"
        with cond:
            assert all(int(d.get("scans processed", 0)) == 0 for d in diags), \
                "no subscriber, yet a cloud was processed"
        n.create_subscription(OccupancyGrid, "/quiet/trav/output/occupancy_grid", on_grid, 5)
        stamp = None
        for i in range(5):
            stamp = 6100 + i
            pub.publish(cloud(pts, stamp))
            if wait(lambda: stamp in grids, "the grid", timeout=10):
                break
        assert stamp in grids, "the subscribed output never came"
        assert wait(lambda: any(d.get("stamp", "").startswith(f"{stamp}.") for d in diags),
                    "the processed cloud's diagnostics")
        with cond:
            d = next(d for d in diags if d.get("stamp", "").startswith(f"{stamp}."))
        published = [w for w in d["publish ms by output"].split() if not w[0].isdigit()]
        assert published == ["grid"], d["publish ms by output"]
        assert proc.poll() is None
    finally:
        t.ex.remove_node(n)
        n.destroy_node()
        proc.terminate()
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def write_bag(path, msgs, topic="/points"):
    """A rosbag2-style MCAP of CDR PointCloud2 messages (uncompressed chunks of 1 MiB: one
    per whole-frame cloud)."""
    from mcap.writer import CompressionType, Writer
    from rclpy.serialization import serialize_message

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="trav-tests")
        sid = w.register_schema("sensor_msgs/msg/PointCloud2", "ros2msg", b"")
        ch = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
        for i, m in enumerate(msgs):
            t = (i + 1) * 100_000_000
            w.add_message(ch, log_time=t, data=serialize_message(m), publish_time=t)
        w.finish()


def test_play_a_cut_bag(node, tmp_path):
    proc, t = node
    pts = rows(OUSTER)
    ref = reference(tmp_path, pts, "play")
    stamps = (5001, 5002, 5003)
    bag = tmp_path / "drive.mcap"
    write_bag(bag, [cloud(pts, s, "organised") for s in stamps])
    data = bag.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 5 // 6])  # in the third cloud; footer lost
    exe = Path(sys.executable).parent / "trav-ros"
    # Best-effort delivery (sensor QoS): a played cloud may be lost on a loaded machine, so
    # the bag is played again, at most three times, as `roundtrip` resends a lost cloud.
    for _ in range(3):
        r = subprocess.run([str(exe), "play", str(cut), "--topic", "/points", "--as", IN,
                            "--rate", "0.5", "--wait", "10"],
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 0, r.stderr
        log = r.stdout + r.stderr
        assert "played 2 clouds" in log and "cut off after 2 complete messages" in log, log
        try:
            t.wait(lambda: 5002 in t.out["labeled"], "the played clouds", timeout=30)
            break
        except AssertionError:
            continue
    else:
        raise AssertionError("no output for the played cloud 5002 in three plays")
    check(t, {k: v[5002] for k, v in t.out.items()}, pts, ref)
    assert 5003 not in t.out["labeled"]
    assert proc.poll() is None


def test_base_frame_moves_the_class_clouds_and_the_grid():
    """`base_frame` + `sensor_to_base`: the class clouds and the grid in the base frame, the
    labelled cloud untouched (through trav.CloudProcessor, the node's processing)."""
    from rclpy.serialization import serialize_message

    pts = rows(KITTI, CROP)
    cdr = serialize_message(cloud(pts, 1))
    plain = trav.CloudProcessor(threads=2).process(cdr)
    up = trav.CloudProcessor(threads=2, base_frame="base_link",
                             sensor_to_base=[0.5, 0.0, 1.5, 0.0, 0.0, 0.0]).process(cdr)
    assert up["labeled"] == plain["labeled"]
    a = deserialize_message(plain["traversable"], PointCloud2)
    b = deserialize_message(up["traversable"], PointCloud2)
    assert (a.header.frame_id, b.header.frame_id) == ("velodyne", "base_link")
    xa, xb = field(a, "x"), field(b, "x")
    za, zb = field(a, "z"), field(b, "z")
    assert len(xa) == len(xb) > 1000
    assert np.allclose(xb, xa + 0.5, atol=1e-5) and np.allclose(zb, za + 1.5, atol=1e-5)
    g = deserialize_message(up["grid"], OccupancyGrid)
    assert g.header.frame_id == "base_link"
    with pytest.raises(ValueError):
        trav.CloudProcessor(base_frame="base_link", sensor_to_base=[float("nan")] * 6)
