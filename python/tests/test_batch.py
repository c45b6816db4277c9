"""trav-batch on a local Ray cluster of 2 workers: its files equal `trav infer`'s and
`trav eval`'s byte for byte, a poisoned input fails alone, a worker killed mid-job has its
items run again, and a rerun resumes from the manifest.

One cluster serves the in-process tests (`ray.init` once); one test runs the installed
`trav-batch` script, which starts its own. Skipped where Ray is not installed
(`scripts/python-check.sh` installs it).
"""

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray")

import trav._batch  # noqa: E402
import trav.batch  # noqa: E402

from test_trav import KITTI, REPO, RELLIS, _mcap_pointcloud2_bag, cli  # noqa: E402

TOPIC = "/velodyne_points"
SEQ = REPO / "data/semantickitti/sequences/00"


@pytest.fixture(scope="module", autouse=True)
def cluster():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             object_store_memory=256 << 20, configure_logging=False)
    yield
    ray.shutdown()


def sub(path, step, tmp, name=None):
    """Every `step`-th point of a .bin scan (a whole scan's spread, few points)."""
    rows = np.fromfile(path, dtype="<f4").reshape(-1, 4)[::step].copy()
    f = tmp / (name or f"{path.stem}_{step}.bin")
    f.parent.mkdir(parents=True, exist_ok=True)
    rows.tofile(f)
    return rows, f


def batch(*args):
    return trav.batch.main([str(a) for a in args])


def manifest(out):
    return [json.loads(line) for line in (out / "manifest.jsonl").read_text().splitlines()]


def last(out):
    m = {}
    for r in manifest(out):
        m[(r["input"], r["item"])] = r
    return m


def same_file(a, b):
    return Path(a).read_bytes() == Path(b).read_bytes()


def test_infer_scans_folders_and_bags_equal_trav_infer(tmp_path):
    folder = tmp_path / "drive"
    scans = [sub(SEQ / f"velodyne/00000{i}.bin", 6, folder, f"00000{i}.bin")[1] for i in (0, 1)]
    _, single = sub(RELLIS, 6, tmp_path)
    a, _ = sub(KITTI, 10, tmp_path)
    r, _ = sub(RELLIS, 9, tmp_path)
    a[::7, :3] = np.nan
    bag = tmp_path / "run.mcap"
    _mcap_pointcloud2_bag(bag, TOPIC, [a, r, a[::2]])
    out = tmp_path / "out"
    rc = batch("infer", folder, single, bag, "--out", out, "--topic", TOPIC, "--grid",
               "--workers", 2, "--batch", 1, "--no-progress")
    assert rc == 0
    ref = tmp_path / "ref"
    (ref / "drive").mkdir(parents=True)
    for s in scans + [single]:
        rel = f"drive/{s.stem}" if s.parent == folder else s.stem
        cli("infer", s, "--out", ref / rel, "--grid", ref / f"{rel}_map")
        for suffix in (".npy", ".ply", "_map.pgm", "_map.yaml"):
            assert same_file(out / f"{rel}{suffix}", ref / f"{rel}{suffix}"), rel + suffix
    cli("infer", bag, "--topic", TOPIC, "--out", ref / "run")
    for f in ("000000.npy", "000001.npy", "000002.npy", "labels.mcap"):
        assert same_file(out / "run" / f, ref / "run" / f), f
    # latency.csv: the same rows but for the measured times.
    rows = [x.split(",")[:8] for x in (out / "run/latency.csv").read_text().splitlines()]
    want = [x.split(",")[:8] for x in (ref / "run/latency.csv").read_text().splitlines()]
    assert rows == want and len(rows) == 4
    m = last(out)
    assert len(m) == 3 + 3 + 1  # scans, clouds, the bag's labels.mcap
    assert all(x["status"] == "done" for x in m.values())
    cloud = m[(str(bag.resolve()), 1)]
    assert cloud["outputs"] == ["run/000001.npy"] and cloud["isa"] and cloud["cpu"]
    assert not (out / ".trav-batch/parts/run").exists()


def test_bits_do_not_depend_on_threads_per_worker(tmp_path):
    _, f = sub(KITTI, 5, tmp_path)
    outs = []
    for tpw in (1, 2):
        out = tmp_path / f"t{tpw}"
        assert batch("infer", f, "--out", out, "--workers", 1, "--threads-per-worker", tpw,
                     "--no-progress") == 0
        outs.append(out / f"{f.stem}.npy")
    assert same_file(*outs)


def test_eval_equals_trav_eval(tmp_path):
    root = tmp_path / "ds/sequences/00"
    for i in range(3):
        sub(SEQ / f"velodyne/00000{i}.bin", 8, root / "velodyne", f"00000{i}.bin")
        lab = np.fromfile(SEQ / f"labels/00000{i}.label", dtype="<u4")[::8]
        (root / "labels").mkdir(exist_ok=True)
        lab.tofile(root / f"labels/00000{i}.label")
    opts = ["--dataset", "semantickitti", "--root", tmp_path / "ds", "--engine", "int8",
            "--rotation-step", "120", "--rotation-scans", "2", "--ply-scans", "2",
            "--bev-scans", "1", "--no-progress"]
    ref = tmp_path / "ref"
    cli("eval", *opts, "--out", ref)
    out = tmp_path / "out"
    assert batch("eval", *opts, "--out", out, "--workers", 2) == 0
    got = json.loads((out / "eval.json").read_text())
    want = json.loads((ref / "eval.json").read_text())
    assert len(got["files"]) == 3  # 2 confusion PLY, 1 bird's-eye PNG
    got["files"] = [str(x).replace(str(out), str(ref)) for x in got["files"]]
    assert got == want
    assert want["summary"][0]["pooled"]["f1"] > 0.5
    assert len(want["summary"][0]["rotation"]["angles_deg"]) == 3
    for p in ref.rglob("*"):
        if p.is_file() and p.name != "eval.json":
            assert same_file(p, out / p.relative_to(ref)), p


def test_poisoned_input_killed_worker_and_resume(tmp_path):
    folder = tmp_path / "in"
    for i in range(3):
        sub(SEQ / f"velodyne/00000{i}.bin", 10, folder, f"00000{i}.bin")
    (folder / "broken.bin").write_bytes(b"not a scan")  # 10 bytes: not x, y, z, i records
    good, _ = sub(KITTI, 12, tmp_path)
    bag = tmp_path / "drive.mcap"
    # Cloud 1 declares 16-byte points but carries 12: it cannot be decoded.
    _mcap_pointcloud2_bag(bag, TOPIC, [good, good[:, :3], good[::2]])
    out = tmp_path / "out"
    marker = tmp_path / "killed"
    cmd = [str(Path(sys.executable).with_name("trav-batch")), "infer", str(folder), str(bag),
           "--out", str(out), "--topic", TOPIC, "--workers", "2", "--batch", "1",
           "--no-progress"]
    env = dict(os.environ, TRAV_BATCH_KILL_ONCE=f"000001.bin={marker}")
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 3, p.stderr  # some items failed
    assert marker.is_file()  # a worker died on 000001.bin and its task ran again
    m = last(out)
    status = {(Path(k[0]).name, k[1]): v["status"] for k, v in m.items()}
    assert status == {
        ("000000.bin", None): "done", ("000001.bin", None): "done",
        ("000002.bin", None): "done", ("broken.bin", None): "failed",
        ("drive.mcap", 0): "done", ("drive.mcap", 1): "failed", ("drive.mcap", 2): "done",
        ("drive.mcap", "bag"): "failed",
    }
    broken = m[(str((folder / "broken.bin").resolve()), None)]
    assert "not a multiple of 16" in broken["error"]
    assert "message 1" in m[(str(bag.resolve()), 1)]["error"]
    ref = tmp_path / "ref"
    ref.mkdir()
    cli("infer", folder / "000001.bin", "--out", ref / "k")
    assert same_file(out / "in/000001.npy", ref / "k.npy")
    assert same_file(out / "in/000001.ply", ref / "k.ply")
    assert not (out / "drive/labels.mcap").exists()

    # Rerun: what is done (with its files unchanged) is skipped; a deleted output and the
    # failed items run again.
    lines = len(manifest(out))
    (out / "in/000002.ply").unlink()
    before = (out / "in/000000.npy").stat().st_mtime_ns
    assert batch(*cmd[1:]) == 3
    new = manifest(out)[lines:]
    again = sorted(((Path(r["input"]).name, r["item"]) for r in new), key=str)
    assert again == sorted([("000002.bin", None), ("broken.bin", None), ("drive.mcap", 1),
                            ("drive.mcap", "bag")], key=str)
    assert (out / "in/000000.npy").stat().st_mtime_ns == before
    cli("infer", folder / "000002.bin", "--out", ref / "r")
    assert same_file(out / "in/000002.ply", ref / "r.ply")


def test_the_model_travels_to_a_worker_without_its_files(tmp_path, monkeypatch):
    """A worker whose machine lacks the card's files runs them from the object store."""
    card = REPO / "models/minkunet34c_v0.5.json"
    argv = ["--model", str(card), "--threads", "1"]
    shipped = trav.batch._ship_model(ray, argv, ["--model"], default_if_absent=False)
    names = sorted(shipped["files"])
    assert names == ["minkunet34c_v0.2-r1.calib.json", "minkunet34c_v0.2-r1.json",
                     "minkunet34c_v0.2-r1.safetensors", "minkunet34c_v0.5.calib.json",
                     "minkunet34c_v0.5.json"]
    # As on another machine: the paths the driver read do not exist here.
    shipped["files"] = {k: (str(tmp_path / "elsewhere" / k), n, h)
                        for k, (_, n, h) in shipped["files"].items()}
    (tmp_path / "tmp").mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    got = trav.batch._worker_argv(argv, shipped)
    copy = Path(got[got.index("--model") + 1])
    assert copy.parent.parent == tmp_path / "tmp/trav-batch-models"
    assert same_file(copy, card)
    _, scan = sub(KITTI, 6, tmp_path)
    trav._batch.InferJob(got).scan(scan, tmp_path / "b")
    cli("infer", scan, "--model", card, "--out", tmp_path / "c")
    assert same_file(tmp_path / "b.npy", tmp_path / "c.npy")
    assert same_file(tmp_path / "b.ply", tmp_path / "c.ply")


def test_a_worker_dying_past_its_retries_fails_its_items_only(tmp_path, monkeypatch):
    folder = tmp_path / "in"
    for i in range(3):
        sub(SEQ / f"velodyne/00000{i}.bin", 20, folder, f"00000{i}.bin")
    monkeypatch.setenv("TRAV_BATCH_KILL_ONCE", f"000002.bin={tmp_path / 'killed'}")
    out = tmp_path / "out"
    assert batch("infer", folder, "--out", out, "--workers", 2, "--retries", 0,
                 "--no-progress") == 3
    m = {Path(k[0]).name: v for k, v in last(out).items()}
    assert {k: v["status"] for k, v in m.items()} == {
        "000000.bin": "done", "000001.bin": "done", "000002.bin": "failed"}
    assert "after 0 retries" in m["000002.bin"]["error"], m["000002.bin"]["error"]
