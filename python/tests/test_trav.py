"""The Python package against the `trav` CLI on the bundled scans: bit-for-bit equal outputs.

The CLI is `$TRAV_BIN`, else `cargo run --release -p trav-host --bin trav` in the repository
(already built when scripts/test.sh runs this). Scans are cropped to keep the suite quick.
"""

import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

import trav

REPO = Path(__file__).resolve().parents[2]
KITTI = REPO / "data/semantickitti/sequences/00/velodyne/000000.bin"
RELLIS = REPO / "data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin"


def cli(*args):
    if os.environ.get("TRAV_BIN"):
        cmd = [os.environ["TRAV_BIN"]]
    else:
        cmd = ["cargo", "run", "-q", "--release", "-p", "trav-host", "--bin", "trav", "--"]
    r = subprocess.run(cmd + [str(a) for a in args], cwd=REPO, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return r.stdout


def crop(path, n, tmp_path):
    """The first n points of a .bin scan, as an (n, 4) array and as a .bin file."""
    rows = np.fromfile(path, dtype="<f4").reshape(-1, 4)[:n].copy()
    f = tmp_path / f"crop_{path.stem}_{n}.bin"
    rows.tofile(f)
    return rows, f


def same_bits(a, b):
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


@pytest.fixture(scope="module")
def model():
    return trav.Model()


def test_infer_equals_cli_int8(model, tmp_path):
    for path in (KITTI, RELLIS):
        rows, f = crop(path, 20000, tmp_path)
        probs, labels = model.infer(rows)  # (N, 4): x, y, z, intensity
        cli("infer", f, "--out", tmp_path / "ref")
        ref = np.load(tmp_path / "ref.npy")
        assert same_bits(probs, ref), path
        assert labels.dtype == np.uint8 and labels.shape == (20000,)
        assert np.array_equal(labels == 255, np.isnan(probs))
        kept = labels != 255
        assert kept.sum() > 10000
        # Labels follow the threshold: every traversable point above every other one.
        p1, p0 = probs[labels == 1], probs[labels == 0]
        assert len(p1) and len(p0) and p1.min() > p0.max()
        assert p1.min() >= model.threshold - 1 / 255


def test_model_properties():
    m = trav.Model(threshold=0.25)
    assert m.engine == "int8" and m.voxel == pytest.approx(0.2) and m.threshold == 0.25
    assert "minkunet34c" in repr(m)
    with pytest.raises(RuntimeError, match="engine `fp16` is not available"):
        trav.Model(engine="fp16")
    with pytest.raises(ValueError, match=r"shape \(N, >= 3\)"):
        m.infer(np.zeros((5, 2), dtype=np.float32))


def test_a_model_card_equals_the_cli_with_that_card(tmp_path):
    card = REPO / "models/minkunet34c_v0.5.json"
    m = trav.Model(model=card)
    assert m.voxel == pytest.approx(0.5) and m.threshold == pytest.approx(0.714)
    rows, f = crop(KITTI, 20000, tmp_path)
    probs, labels = m.infer(rows)
    cli("infer", f, "--model", card, "--out", tmp_path / "ref")
    assert same_bits(probs, np.load(tmp_path / "ref.npy"))
    p1 = probs[labels == 1]
    assert len(p1) and p1.min() >= 0.714 - 1 / 255


# One 16-bit card: the 16-bit weight card (models/minkunet34c_v0.5-w16.json) takes the same
# path through the bindings (a card naming its calibration), and the Rust suite tests it.
@pytest.mark.parametrize("card, float_card", [("minkunet34c_v0.2-a16.json", "minkunet34c_v0.2.json")])
def test_the_16_bit_cards_equal_the_cli_and_track_float(tmp_path, card, float_card):
    card = REPO / "models" / card
    m = trav.Model(model=card)
    rows, f = crop(KITTI, 20000, tmp_path)
    probs, labels = m.infer(rows)
    cli("infer", f, "--model", card, "--out", tmp_path / "ref")
    assert same_bits(probs, np.load(tmp_path / "ref.npy"))
    if float_card:
        fm = trav.Model(engine="float", model=REPO / "models" / float_card)
    else:
        fm = trav.Model(engine="float")
    _, float_labels = fm.infer(rows)
    kept = labels != 255
    assert np.array_equal(kept, float_labels != 255)
    assert np.mean(labels[kept] == float_labels[kept]) >= 0.999


def test_infer_equals_cli_float(tmp_path):
    rows, f = crop(KITTI, 4000, tmp_path)
    m = trav.Model(engine="float")
    assert m.engine == "float"
    probs, labels = m.infer(rows[:, :3].copy())
    cli("infer", f, "--engine", "float", "--out", tmp_path / "ref")
    assert same_bits(probs, np.load(tmp_path / "ref.npy"))
    assert np.array_equal(labels == 255, np.isnan(probs))
    assert np.array_equal(labels[labels != 255], (probs[labels != 255] >= m.threshold))


def test_features_equal_cli(tmp_path):
    rows, f = crop(RELLIS, 30000, tmp_path)
    feats = trav.features(rows)
    cli("features", f, "--out", tmp_path / "f.npy")
    assert same_bits(feats, np.load(tmp_path / "f.npy"))
    assert feats.shape == (30000, 2)


def test_read_scan():
    s = trav.read_scan(KITTI)
    raw = np.fromfile(KITTI, dtype="<f4").reshape(-1, 4)
    assert same_bits(s["points"], raw[:, :3].copy())
    assert same_bits(s["intensity"], raw[:, 3].copy())
    assert s["labels"].dtype == np.uint32 and len(s["labels"]) == len(raw)
    with pytest.raises(RuntimeError, match="unknown scan format"):
        trav.read_scan(REPO / "README.md")


def test_occupancy_grid_equals_cli_map(model, tmp_path):
    rows, f = crop(KITTI, 20000, tmp_path)
    probs, labels = model.infer(rows)
    grid = trav.occupancy_grid(rows, probs, labels)
    assert grid.shape == (460, 460) and grid.dtype == np.int8
    cli("infer", f, "--out", tmp_path / "ref", "--grid", tmp_path / "map")
    pgm = (tmp_path / "map.pgm").read_bytes()
    payload = np.frombuffer(pgm[-460 * 460:], dtype=np.uint8).reshape(460, 460)
    # map_server's PGM: top row = largest y, grey 254 (free) .. 0 (occupied), 205 unknown.
    o = grid.astype(np.int32)
    grey = np.where(o == -1, 205, (254 * (100 - np.clip(o, 0, 100)) + 50) // 100)
    assert np.array_equal(grey[::-1].astype(np.uint8), payload)
    assert (grid != -1).sum() > 100


def test_threads_share_a_model(model, tmp_path):
    rows, _ = crop(RELLIS, 8000, tmp_path)
    want = model.infer(rows)
    got = [None, None]

    def run(i):
        got[i] = model.infer(rows)

    ts = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    for g in got:
        assert same_bits(g[0], want[0]) and same_bits(g[1], want[1])


def test_infer_releases_the_gil(model, tmp_path):
    # While another thread is inside infer, this thread keeps running Python code. With a
    # 1 us switch interval the threads alternate every few bytecodes whenever both want the
    # GIL, so if infer held it, this loop could only run for the few slices around the call
    # (hundreds of spins); with the GIL released it runs for the whole call (millions).
    rows, _ = crop(KITTI, 30000, tmp_path)
    started, done = threading.Event(), []
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        t = threading.Thread(target=lambda: (started.set(), done.append(model.infer(rows))))
        t.start()
        started.wait()
        spins = 0
        while t.is_alive():
            spins += 1
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert done and spins > 20000, spins


def _mcap_pointcloud2_bag(path, topic, clouds):
    """A minimal MCAP written independently of the Rust code: no chunks, no summary (as a
    recorder killed before closing leaves it), one PointCloud2 (x, y, z, intensity float32
    little-endian, big-endian CDR) per array of `clouds`."""
    import struct

    def s(b):
        b = b.encode() if isinstance(b, str) else b
        return struct.pack("<I", len(b)) + b

    def rec(op, body):
        return struct.pack("<BQ", op, len(body)) + body

    def cdr_cloud(i, pts):
        # Big-endian CDR: each primitive aligned to its size from the end of the 4-byte header.
        out = bytearray()

        def al(n):
            out.extend(b"\0" * (-len(out) % n))

        def u32(v):
            al(4)
            out.extend(struct.pack(">I", v))

        def st(t):
            u32(len(t) + 1)
            out.extend(t.encode() + b"\0")

        u32(100 + i), u32(7), st("lidar")  # stamp, frame_id
        u32(1), u32(len(pts))  # height, width
        u32(4)
        for k, name in enumerate("x y z intensity".split()):
            st(name), u32(4 * k), out.append(7), u32(1)
        out.append(0)  # is_bigendian
        u32(16), u32(16 * len(pts))
        data = np.ascontiguousarray(pts, dtype="<f4").tobytes()
        u32(len(data))
        out.extend(data)
        out.append(0)  # is_dense
        return b"\0\0\0\0" + bytes(out)

    b = b"\x89MCAP0\r\n"
    b += rec(0x01, s("ros2") + s("pytest"))
    b += rec(0x03, struct.pack("<H", 1) + s("sensor_msgs/msg/PointCloud2") + s("ros2msg") + s("x"))
    b += rec(0x04, struct.pack("<HH", 1, 1) + s(topic) + s("cdr") + struct.pack("<I", 0))
    for i, pts in enumerate(clouds):
        t = 10**9 * (i + 1)
        b += rec(0x05, struct.pack("<HIQQ", 1, i, t, t) + cdr_cloud(i, pts))
    b += rec(0x0F, struct.pack("<I", 0))
    b += rec(0x02, struct.pack("<QQI", 0, 0, 0))
    b += b"\x89MCAP0\r\n"
    path.write_bytes(b)


def test_bag_without_summary_read_and_inferred_as_arrays(model, tmp_path):
    a, _ = crop(KITTI, 6000, tmp_path)
    r, _ = crop(RELLIS, 5000, tmp_path)
    a[::9, :3] = np.nan  # NaN points: dropped, kept in the output rows
    bag = tmp_path / "b.mcap"
    _mcap_pointcloud2_bag(bag, "/velodyne_points", [a, r])
    msgs = trav.read_bag(bag, "/velodyne_points")
    assert [m["frame_id"] for m in msgs] == ["lidar", "lidar"]
    stamps = [(m["sec"], m["nanosec"], m["log_time"]) for m in msgs]
    assert stamps == [(100, 7, 10**9), (101, 7, 2 * 10**9)]
    for m, want in zip(msgs, (a, r)):
        assert same_bits(m["points"], want[:, :3].copy())
    out = tmp_path / "out"
    cli("infer", bag, "--topic", "/velodyne_points", "--out", out)
    for i, want in enumerate((a, r)):
        probs, _ = model.infer(want)
        assert same_bits(np.load(out / f"{i:06d}.npy"), probs)
    assert np.isnan(np.load(out / "000000.npy")[::9]).all()
    assert not (out / "000002.npy").exists()
