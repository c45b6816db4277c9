"""Benchmark of the `trav` node against the real middleware (not a test: it measures).

Starts `trav-ros` as its own process, publishes a bundled scan as its LiDAR driver would
(`clouds.py`) and reads the node's outputs and /diagnostics:

    python ros/bench/soak.py --scan hdl64 --closed 10          # latency: one cloud at a time
    python ros/bench/soak.py --scan os1_64 --rate 10 --duration 300   # soak: 10 Hz for 5 min

`--closed N` sends the next cloud only when the previous one's outputs arrived (no waiting
in the node): the per-cloud latency and what the node adds to the network's time (decode,
copies, encode of all outputs, publish). `--rate R --duration S` streams open loop: latest
wins, so a network slower than the rate skips clouds; reports latency percentiles, skipped
clouds and the node's RSS over time (sampled from /proc each second). Discovery stays on
this machine (LOCALHOST) on a domain id of its own. Prints one JSON object (and writes it to
--out).
"""

import argparse
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
from trav_ros.cli import PROFILE  # noqa: E402

os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE", str(PROFILE))

import numpy as np  # noqa: E402
import rclpy  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import qos_profile_sensor_data  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from sensor_msgs.msg import PointCloud2  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
import clouds  # noqa: E402

IN = "/trav_bench/points"


def rss_kib(pid):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def stamp_of(cdr):
    """(sec, nanosec) of a CDR PointCloud2 (little-endian encapsulation: header first)."""
    return int.from_bytes(cdr[4:8], "little", signed=True), int.from_bytes(cdr[8:12], "little")


def pct(v, q):
    return float(np.percentile(v, q)) if len(v) else float("nan")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scan", choices=("hdl64", "os1_64"), default="hdl64")
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--closed", type=int, default=0, help="N clouds, one at a time")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--out", type=Path)
    a = ap.parse_args()

    msg, pts = getattr(clouds, a.scan)()
    exe = Path(sys.executable).parent / "trav-ros"
    node = subprocess.Popen(
        [str(exe), "--ros-args", "-r", f"~/input/points:={IN}", "-p", f"threads:={a.threads}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rclpy.init()
    n = rclpy.create_node("trav_bench")
    pub = n.create_publisher(PointCloud2, IN, qos_profile_sensor_data)
    lock = threading.Condition()
    sent, got, diags = {}, {}, []

    def on_labeled(raw):
        t = time.monotonic()
        with lock:
            got.setdefault(stamp_of(raw), t)
            lock.notify_all()

    def on_diag(m):
        for s in m.status:
            d = {kv.key: kv.value for kv in s.values}
            with lock:
                diags.append(d)

    n.create_subscription(PointCloud2, "/trav/output/labeled", on_labeled, 5, raw=True)
    n.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)
    ex = SingleThreadedExecutor()
    ex.add_node(n)
    spin = threading.Thread(target=ex.spin, daemon=True)
    spin.start()
    end = time.monotonic() + 120
    while (pub.get_subscription_count() == 0 or n.count_publishers("/trav/output/labeled") == 0):
        assert time.monotonic() < end, "the node did not come up"
        time.sleep(0.1)
    time.sleep(1.0)

    rss = []
    t_start = time.monotonic()
    i = 0

    def send():
        nonlocal i
        i += 1
        msg.header.stamp.sec, msg.header.stamp.nanosec = i, 0
        cdr = serialize_message(msg)
        with lock:
            sent[(i, 0)] = time.monotonic()
        pub.publish(cdr)
        return (i, 0)

    last_rss = 0.0
    if a.closed:
        for _ in range(a.closed):
            s = send()
            t0 = time.monotonic()
            with lock:
                while s not in got and time.monotonic() - t0 < 60:
                    lock.wait(1.0)
            rss.append((time.monotonic() - t_start, rss_kib(node.pid)))
    else:
        period = 1.0 / a.rate
        t_next = time.monotonic()
        while time.monotonic() - t_start < a.duration:
            send()
            now = time.monotonic()
            if now - last_rss >= 1.0:
                rss.append((now - t_start, rss_kib(node.pid)))
                last_rss = now
            t_next += period
            time.sleep(max(0.0, t_next - time.monotonic()))
        time.sleep(5.0)  # the last cloud in flight
    alive = node.poll() is None
    ex.shutdown()
    spin.join(timeout=10)
    node.terminate()
    node.wait(timeout=30)
    n.destroy_node()
    rclpy.shutdown()

    with lock:
        lat = [1e3 * (got[s] - sent[s]) for s in sent if s in got]
        ok = [d for d in diags if "network ms" in d]
    f = lambda k: [float(d[k]) for d in ok]  # noqa: E731
    added = [float(d["processing ms"]) - float(d["network ms"]) + float(d["publish ms"])
             for d in ok]
    last = diags[-1] if diags else {}
    r = [v for _, v in rss]
    half = len(r) // 2
    out = {
        "scan": a.scan,
        "points": int(len(pts)),
        "message_bytes": len(msg.data),
        "mode": f"closed {a.closed}" if a.closed else f"{a.rate} Hz for {a.duration} s",
        "sent": len(sent),
        "outputs": len(lat),
        "node_alive": alive,
        "scans_processed": int(last.get("scans processed", 0)),
        "scans_skipped_busy": int(last.get("scans skipped while busy", 0)),
        "scans_refused": int(last.get("scans refused", 0)),
        "kernel_path": last.get("kernel path"),
        "latency_ms_p50_p90_p99_max": [pct(lat, 50), pct(lat, 90), pct(lat, 99),
                                       max(lat) if lat else float("nan")],
        "network_ms_median": pct(f("network ms"), 50),
        "decode_ms_median": pct(f("decode ms"), 50),
        "encode_ms_median": pct(f("encode ms"), 50),
        "publish_ms_median": pct(f("publish ms"), 50),
        "publish_ms_median_by_output": {
            k: pct([float(d["publish ms by output"].split()[2 * j + 1]) for d in ok], 50)
            for j, k in enumerate(ok[0]["publish ms by output"].split()[::2])} if ok else {},
        "node_added_ms_p50_p90_max": [pct(added, 50), pct(added, 90),
                                      max(added) if added else float("nan")],
        "rss_mib_first_last_max": [r[0] / 1024 if r else 0, r[-1] / 1024 if r else 0,
                                   max(r) / 1024 if r else 0],
        "rss_mib_mean_first_half_second_half": [
            float(np.mean(r[:half])) / 1024 if half else 0,
            float(np.mean(r[half:])) / 1024 if half else 0],
    }
    s = json.dumps(out, indent=1)
    print(s)
    if a.out:
        a.out.write_text(s + "\n")


if __name__ == "__main__":
    main()
