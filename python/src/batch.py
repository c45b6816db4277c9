"""trav-batch: trav infer and trav eval over whole datasets and fleets' bags, on Ray.

    trav-batch infer INPUT... --out DIR [--topic T] [--grid] [trav infer options]
    trav-batch eval --dataset D --root R --out DIR [trav eval options]
    common: --ray-address local|ADDRESS --workers N --threads-per-worker K --batch B

Each item (a scan, a bag's cloud, a scan of an evaluation) runs in a Ray task through the
package's bindings of the code the `trav` commands run (`trav._batch`, `trav_host::batch`),
so every file is the one `trav infer` / `trav eval` writes, bit for bit. Workers return
their files' bytes; this process writes them (atomically), so workers need no shared
folder for outputs, and the model's files travel through Ray's object store (a worker uses
its own copy only when it holds the same bytes at the same path). Scans are read by path
on the workers (on a cluster: shared storage); a bag is streamed once by this process and
its clouds' messages reach the tasks through the object store.

DIR/manifest.jsonl gets one line per item as it ends: input, item (a bag's cloud index),
outputs, status (done / failed), error, seconds, isa (kernel path), cpu, host, the
outputs' SHA-256. A corrupt input is recorded as failed and the rest goes on; a task
whose worker dies is retried (--retries); rerunning the same command skips the items whose
last line is done and whose outputs exist with those digests. Exit status: 0, or 3 when
some item failed (its line says why).

This module is run by the extension (`trav.batch`); it imports `trav` and Ray only inside
functions, since it is built while `trav` initialises.
"""

import argparse
import hashlib
import json
import os
import pickle
import shutil
import socket
import sys
import tempfile
import time
from pathlib import Path

SCAN_SUFFIXES = (".bin", ".ply", ".pcd")
EXIT_FAILED_ITEMS = 3
_CACHE = {}


def _native():
    import trav._batch as b

    return b


def _sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _cpu():
    """`AMD EPYC (family 25, model 1, 2 CPUs)`: the first CPU of /proc/cpuinfo."""
    info = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if not line.strip():
                    break
                k, _, v = line.partition(":")
                info.setdefault(k.strip(), v.strip())
    except OSError:
        pass
    import platform

    name = info.get("model name") or platform.processor() or platform.machine()
    if "cpu family" in info:
        name += f" (family {info['cpu family']}, model {info.get('model', '?')}, "
        name += f"{os.cpu_count()} CPUs)"
    return name


def _write_atomic(path, data):
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".partial")
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


# ---------------------------------------------------------------- the manifest


class Manifest:
    """DIR/manifest.jsonl: one JSON line per finished item; the last line of an item wins."""

    def __init__(self, path, out):
        self.path = Path(path)
        self.out = Path(out)
        self.last = {}
        if self.path.is_file():
            with open(self.path) as f:
                for line in f:
                    try:
                        r = json.loads(line)
                    except ValueError:
                        continue  # a line cut by a crash
                    self.last[(r.get("input"), r.get("item"))] = r
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = open(self.path, "a")

    def done(self, key):
        """Whether the item's last line says done and its outputs exist with those digests."""
        r = self.last.get(key)
        if not r or r.get("status") != "done":
            return False
        for rel, digest in (r.get("sha256") or {}).items():
            p = self.out / rel
            if not p.is_file() or _sha256(p) != digest:
                return False
        return True

    def record(self, key, status, outputs=(), error=None, seconds=None, isa=None, cpu=None,
               host=None, digests=None):
        r = {
            "input": key[0],
            "item": key[1],
            "outputs": [str(o) for o in outputs],
            "status": status,
            "error": error,
            "seconds": None if seconds is None else round(seconds, 4),
            "isa": isa,
            "cpu": cpu,
            "host": host,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "sha256": ({str(o): (digests or {}).get(str(o)) or _sha256(self.out / o)
                        for o in outputs} if status == "done" else {}),
        }
        self.last[key] = r
        self.f.write(json.dumps(r) + "\n")
        self.f.flush()
        os.fsync(self.f.fileno())

    def close(self):
        self.f.close()


# ---------------------------------------------------------------- progress


class Progress:
    """Items done and failed, the rate and the ETA on stderr (a bar on a terminal)."""

    def __init__(self, total, what, enabled=True):
        self.total, self.what, self.enabled = total, what, enabled
        self.done = self.failed = self.skipped = 0
        self.t0 = time.monotonic()
        self.last_print = 0.0
        self.tty = sys.stderr.isatty()

    def add(self, done=0, failed=0, skipped=0):
        self.done += done
        self.failed += failed
        self.skipped += skipped
        self.show()

    def line(self):
        n = self.done + self.failed
        ran = n - self.skipped
        dt = time.monotonic() - self.t0
        rate = ran / dt if dt > 0 and ran > 0 else 0.0
        left = self.total - n
        eta = time.strftime("%H:%M:%S", time.gmtime(left / rate)) if rate > 0 else "--:--:--"
        width = 30
        fill = int(width * n / self.total) if self.total else width
        return (f"[{'#' * fill}{'.' * (width - fill)}] {n}/{self.total} {self.what}: "
                f"{self.done} done ({self.skipped} already), {self.failed} failed, "
                f"{rate:.2f}/s, ETA {eta}")

    def show(self, final=False):
        if not self.enabled:
            return
        now = time.monotonic()
        if self.tty:
            if final or now - self.last_print > 0.1:
                sys.stderr.write("\r" + self.line() + ("\n" if final else ""))
                sys.stderr.flush()
                self.last_print = now
        elif final or now - self.last_print > 10:
            sys.stderr.write(self.line() + "\n")
            self.last_print = now


# ---------------------------------------------------------------- the model travels


def _option(argv, name):
    """The value of `--name V` / `--name=V` in argv (the last one), or None."""
    v = None
    for i, a in enumerate(argv):
        if a == name and i + 1 < len(argv):
            v = argv[i + 1]
        elif a.startswith(name + "="):
            v = a[len(name) + 1:]
    return v


def _replace_option(argv, name, value):
    out, skip = [], False
    for i, a in enumerate(argv):
        if skip:
            skip = False
            continue
        if a == name and i + 1 < len(argv):
            skip = True
            continue
        if a.startswith(name + "="):
            continue
        out.append(a)
    return out + [name, str(value)]


def _ship_model(ray, argv, options, default_if_absent):
    """The model's files into the object store: a description for the workers, or None."""
    b = _native()
    files, named = {}, {}
    for opt in options:
        v = _option(argv, opt)
        if v is None and opt == "--model" and default_if_absent:
            d = b.default_model()
            v = str(d) if Path(d).is_file() else None
            if v is not None:
                named[opt] = (v, True)
        elif v is not None:
            named[opt] = (v, False)
        if v is None:
            continue
        paths = b.model_files(Path(v)) if opt == "--model" else [Path(v)]
        for p in paths:
            files[str(Path(p).resolve())] = None
    if not files:
        return None
    root = os.path.commonpath([str(Path(p).parent) for p in files])
    payload, meta = {}, {}
    for p in sorted(files):
        data = Path(p).read_bytes()
        rel = os.path.relpath(p, root)
        payload[rel] = data
        meta[rel] = (p, len(data), hashlib.sha256(data).hexdigest())
    digest = hashlib.sha256(json.dumps(sorted(meta.items())).encode()).hexdigest()[:16]
    named_rel = {o: (os.path.relpath(str(Path(v).resolve()), root), implicit)
                 for o, (v, implicit) in named.items()}
    return {"digest": digest, "files": meta, "named": named_rel, "ref": [ray.put(payload)]}


def _worker_argv(argv, model):
    """argv for this worker: the model's own paths when this machine has the same bytes
    there, else a copy of the files from the object store (once per machine)."""
    if model is None:
        return argv
    key = ("model", model["digest"])
    if key not in _CACHE:
        local = all(Path(p).is_file() and Path(p).stat().st_size == n and _sha256(p) == h
                    for p, n, h in model["files"].values())
        if local:
            _CACHE[key] = None
        else:
            import ray

            root = Path(tempfile.gettempdir()) / "trav-batch-models" / model["digest"]
            if not (root / ".complete").is_file():
                payload = ray.get(model["ref"][0])
                tmp = Path(tempfile.mkdtemp(prefix=model["digest"], dir=root.parent
                                            if root.parent.is_dir() else None))
                for rel, data in payload.items():
                    (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                    (tmp / rel).write_bytes(data)
                (tmp / ".complete").write_text("")
                root.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.rename(tmp, root)
                except OSError:
                    shutil.rmtree(tmp, ignore_errors=True)  # another worker was first
            _CACHE[key] = root
    root = _CACHE[key]
    if root is None:
        return argv
    for opt, (rel, _implicit) in model["named"].items():
        argv = _replace_option(argv, opt, root / rel)
    return argv


def _fault_hook(path, spec):
    """Test hook: TRAV_BATCH_KILL_ONCE=SUBSTRING=MARKER (in the driver's environment) kills
    the worker (as a crash or an out-of-memory kill would) the first time any worker
    reaches an input naming SUBSTRING (MARKER, a file all workers see, records it)."""
    if not spec or "=" not in spec:
        return
    sub, marker = spec.split("=", 1)
    if sub in str(path):
        try:
            fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return
        os.close(fd)
        os._exit(137)


# ---------------------------------------------------------------- worker tasks


def _infer_task(items, argv, model, opts):
    """Runs scans and bag clouds (read by the driver); one result per scan or cloud (never
    raises for an item)."""
    t_task = time.monotonic()
    host, cpu = socket.gethostname(), _cpu()
    try:
        argv = _worker_argv(argv, model)
        key = ("infer", tuple(argv))
        if key not in _CACHE:
            _CACHE[key] = _native().InferJob(list(argv))
        job = _CACHE[key]
        setup_error = None
    except Exception as e:  # noqa: BLE001 - reported per item
        job, setup_error = None, f"{type(e).__name__}: {e}"
    out = []
    for it in items:
        base = {"host": host, "cpu": cpu, "pid": os.getpid()}
        if job is None:
            out.extend(dict(base, key=k, status="failed", error=setup_error)
                       for k in _item_keys(it))
            continue
        base["isa"] = job.isa
        _fault_hook(it["input"], opts.get("kill_once"))
        with tempfile.TemporaryDirectory(prefix="trav-batch-") as tmp:
            t0 = time.monotonic()
            if it["kind"] == "scan":
                try:
                    name = Path(it["out"]).name
                    grid = Path(tmp, name + "_map") if it["grid"] else None
                    written = job.scan(Path(it["input"]), Path(tmp, name), grid)
                    parent = Path(it["out"]).parent
                    files = {str(parent / Path(w).name): Path(w).read_bytes() for w in written}
                    out.append(dict(base, key=_item_keys(it)[0], status="done", files=files,
                                    seconds=time.monotonic() - t0))
                except Exception as e:  # noqa: BLE001
                    out.append(dict(base, key=_item_keys(it)[0], status="failed",
                                    error=f"{type(e).__name__}: {e}",
                                    seconds=time.monotonic() - t0))
                continue
            try:
                clouds = job.clouds(it["topic"], it["raw"], Path(tmp))
            except Exception as e:  # noqa: BLE001
                err = f"{type(e).__name__}: {e}"
                out.extend(dict(base, key=k, status="failed", error=err) for k in _item_keys(it))
                continue
            dt = (time.monotonic() - t0) / max(1, len(clouds))
            for c in clouds:
                k = (it["input"], c["index"])
                if c["error"] is not None:
                    out.append(dict(base, key=k, status="failed", error=c["error"], seconds=dt))
                    continue
                rel = f"{it['out']}/{c['index']:06d}.npy"
                part = (c["log_time"], c["publish_time"], c["cloud"], c["grid"], c["csv"])
                out.append(dict(base, key=k, status="done", seconds=dt,
                                files={rel: Path(c["npy"]).read_bytes()}, part=part))
    if out:
        out[0]["task_seconds"] = time.monotonic() - t_task
    return out


def _item_keys(it):
    if it["kind"] == "scan":
        return [(it["input"], None)]
    return [(it["input"], i) for i in range(it["start"], it["end"])]


def _eval_task(items, argv, model, opts):
    """Computes each scan's network probabilities at its angles, `threads` scans at a time
    (as `trav eval` runs scans in parallel); one result per item, in order."""
    host, cpu = socket.gethostname(), _cpu()
    try:
        argv = _worker_argv(argv, model)
        key = ("eval", tuple(argv))
        if key not in _CACHE:
            _CACHE[key] = _native().EvalNetworks(list(argv))
        nets = _CACHE[key]
        setup_error = None
    except Exception as e:  # noqa: BLE001
        nets, setup_error = None, f"{type(e).__name__}: {e}"

    def one(item):
        index, scan, angles = item
        base = {"key": (scan, None), "index": index, "host": host, "cpu": cpu,
                "isa": None, "pid": os.getpid()}
        if nets is None:
            return dict(base, status="failed", error=setup_error)
        _fault_hook(scan, opts.get("kill_once"))
        t0 = time.monotonic()
        try:
            probs = nets.probabilities(index, Path(scan), list(angles))  # releases the GIL
            return dict(base, status="done", files=dict(probs), seconds=time.monotonic() - t0)
        except Exception as e:  # noqa: BLE001
            return dict(base, status="failed", error=f"{type(e).__name__}: {e}",
                        seconds=time.monotonic() - t0)

    threads = opts.get("threads", 1)
    if threads <= 1 or len(items) <= 1:
        return [one(it) for it in items]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads) as pool:
        return list(pool.map(one, items))


# ---------------------------------------------------------------- the driver


def _task_opts(args):
    return {"threads": args.threads_per_worker,
            "kill_once": os.environ.get("TRAV_BATCH_KILL_ONCE")}


def _start_ray(args):
    """Ray, the tasks in flight, and whether this call started Ray (so stops it). A process
    already connected (`ray.init()` before `trav.batch.main`) keeps its cluster."""
    import ray

    tpw = args.threads_per_worker
    owned = not ray.is_initialized()
    if not owned:
        pass
    elif args.ray_address == "local":
        cpus = args.workers * tpw if args.workers else None
        ray.init(address="local", num_cpus=cpus, include_dashboard=False, log_to_driver=False,
                 object_store_memory=args.object_store_mb << 20, configure_logging=False)
    else:
        ray.init(address=args.ray_address, log_to_driver=False, configure_logging=False)
    workers = args.workers or max(1, int(ray.cluster_resources().get("CPU", 1) // tpw))
    return ray, workers, owned


def _run_tasks(ray, fn, tasks, workers, tpw, retries, on_results, on_lost):
    """Runs `tasks` (argument tuples of `fn`, taken from the iterable as room frees up)
    with at most `workers` in flight."""
    remote = ray.remote(num_cpus=tpw, max_retries=retries)(fn)
    pending = iter(tasks)
    inflight = {}
    more = True
    while more or inflight:
        while more and len(inflight) < workers:
            t = next(pending, None)
            if t is None:
                more = False
                break
            inflight[remote.remote(*t)] = t
        ready, _ = ray.wait(list(inflight), num_returns=1, timeout=1.0)
        for ref in ready:
            t = inflight.pop(ref)
            try:
                results = ray.get(ref)
            except Exception as e:  # noqa: BLE001 - the worker died more than `retries` times
                on_lost(t, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
                           f" (after {retries} retries)")
                continue
            on_results(results)


def _common(p):
    p.add_argument("--ray-address", default="local",
                   help="`local` (a cluster on this machine, the default) or a cluster's address")
    p.add_argument("--workers", type=int, default=None,
                   help="tasks in flight (default: the cluster's CPUs / threads per worker)")
    p.add_argument("--threads-per-worker", type=int, default=1,
                   help="threads of each task's engine (the output bits do not depend on it)")
    p.add_argument("--batch", type=int, default=None,
                   help="items per task (default: infer 1 scan or 8 bag clouds; eval one scan "
                   "per thread)")
    p.add_argument("--retries", type=int, default=3,
                   help="times a task whose worker died is run again")
    p.add_argument("--object-store-mb", type=int, default=512,
                   help="object store of a local cluster, MiB")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _parser():
    p = argparse.ArgumentParser(prog="trav-batch", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    i = sub.add_parser("infer", help="trav infer over scans, folders of scans and bags",
                       description="trav infer over scans, folders of scans and ROS 2 bags; "
                       "other options go to trav infer (--model, --engine, --threshold, "
                       "--voxel, --isa, --grid-resolution, ...)")
    i.add_argument("inputs", nargs="+", type=Path)
    i.add_argument("--out", required=True, type=Path, help="output folder")
    i.add_argument("--topic", help="the PointCloud2 topic of the bags")
    i.add_argument("--grid", action="store_true",
                   help="also each scan's occupancy grid, OUT_map.pgm + .yaml")
    _common(i)
    e = sub.add_parser("eval", help="trav eval with the networks run on Ray",
                       description="trav eval (all its options) with each scan's networks run "
                       "in Ray tasks; writes what trav eval writes into --out")
    _common(e)
    return p


def _plan_infer(args, failed_early):
    """Items of `trav-batch infer`: scans and bag ranges, outputs relative to DIR."""
    b = _native()
    out_of = {}
    items = []

    def add(kind, path, rel, **kw):
        path = str(Path(path).resolve())
        if rel in out_of and out_of[rel] != path:
            raise SystemExit(f"trav-batch: {out_of[rel]} and {path} would both write {rel}")
        out_of[rel] = path
        items.append(dict(kind=kind, input=path, out=rel, **kw))

    def add_bag(path, rel):
        if not args.topic:
            raise SystemExit(f"trav-batch: {path} is a ROS 2 bag: give --topic")
        try:
            n = b.bag_clouds(Path(path), args.topic)
        except Exception as e:  # noqa: BLE001
            failed_early.append(((str(Path(path).resolve()), None), f"{type(e).__name__}: {e}"))
            return
        add("bag", path, rel, topic=args.topic, start=0, end=n, clouds=n)

    for inp in args.inputs:
        if inp.is_dir():
            found = sorted(p for p in inp.rglob("*") if p.is_file()
                           and p.suffix.lower() in SCAN_SUFFIXES + (".mcap",))
            for p in found:
                rel = str(Path(inp.resolve().name) / p.relative_to(inp).with_suffix(""))
                if p.suffix.lower() == ".mcap":
                    add_bag(p, rel)
                else:
                    add("scan", p, rel, grid=args.grid)
        elif inp.suffix.lower() == ".mcap":
            add_bag(inp, inp.stem)
        else:
            add("scan", inp, inp.stem, grid=args.grid)
    return items


def _infer(args, rest):
    ray, workers, owned = _start_ray(args)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    manifest = Manifest(out / "manifest.jsonl", out)
    failed_early = []
    items = _plan_infer(args, failed_early)
    parts_root = out / ".trav-batch" / "parts"
    bags = {}  # input -> (out rel, topic, clouds)
    for it in items:
        if it["kind"] == "bag":
            bags[it["input"]] = (it["out"], it["topic"], it["clouds"])
    total = sum(len(_item_keys(it)) for it in items) + len(failed_early)
    progress = Progress(total, "items", not args.no_progress)
    for key, err in failed_early:
        manifest.record(key, "failed", error=err)
        progress.add(failed=1)

    def part_path(inp, index):
        return parts_root / bags[inp][0] / f"{index:06d}.part"

    # Resume: the scans done before; a bag whose labels.mcap is done. A bag's clouds are
    # read here, once, in batches (`tasks`), and a batch whose clouds are all done is skipped.
    scans = []
    for it in items:
        keys = _item_keys(it)
        if (it["kind"] == "bag" and manifest.done((it["input"], "bag"))) or (
                it["kind"] == "scan" and manifest.done(keys[0])):
            progress.add(done=len(keys), skipped=len(keys))
        elif it["kind"] == "scan":
            scans.append(it)
    step = 1 if args.batch is None else args.batch
    model = _ship_model(ray, rest, ["--model"], default_if_absent=False)
    if model is None and _option(rest, "--engine") == "float":
        model = _ship_model(ray, rest, ["--model"], default_if_absent=True)
    opts = _task_opts(args)

    def tasks():
        for i in range(0, len(scans), step):
            yield (scans[i:i + step], rest, model, opts)
        for it in items:
            if it["kind"] != "bag" or manifest.done((it["input"], "bag")):
                continue
            n, s = it["clouds"], 0
            try:
                stream = _native().BagStream(Path(it["input"]), it["topic"])
            except Exception as e:  # noqa: BLE001
                lost(it, 0, n, f"{type(e).__name__}: {e}")
                continue
            while s < n:
                try:
                    raw = stream.next_batch(args.batch or 8)
                    if not raw:
                        raise RuntimeError(f"the bag ended after {s} of its {n} clouds")
                except Exception as e:  # noqa: BLE001
                    lost(it, s, n, f"{type(e).__name__}: {e}")
                    break
                chunk = dict(it, start=s, end=s + len(raw))
                s += len(raw)
                keys = _item_keys(chunk)
                if all(manifest.done(k) and part_path(*k).is_file() for k in keys):
                    progress.add(done=len(keys), skipped=len(keys))
                    continue
                yield ([dict(chunk, raw=raw)], rest, model, opts)

    def lost(it, s, n, err):
        for i in range(s, n):
            manifest.record((it["input"], i), "failed", (), err)
            stats["failed"] += 1
            progress.add(failed=1)

    stats = {"failed": 0, "seconds": []}

    def on_results(results):
        for r in results:
            key = tuple(r["key"])
            if r["status"] == "done":
                digests = {}
                for rel, data in r["files"].items():
                    _write_atomic(out / rel, data)
                    digests[rel] = hashlib.sha256(data).hexdigest()
                if "part" in r:
                    _write_atomic(part_path(key[0], key[1]), pickle.dumps(r["part"]))
                manifest.record(key, "done", list(r["files"]), None, r.get("seconds"),
                                r.get("isa"), r.get("cpu"), r.get("host"), digests)
                stats["seconds"].append(r.get("seconds") or 0.0)
                progress.add(done=1)
            else:
                manifest.record(key, "failed", (), r.get("error"), r.get("seconds"),
                                r.get("isa"), r.get("cpu"), r.get("host"))
                stats["failed"] += 1
                progress.add(failed=1)

    def on_lost(task, err):
        for it in task[0]:
            for k in _item_keys(it):
                manifest.record(k, "failed", (), err)
                stats["failed"] += 1
                progress.add(failed=1)

    t0 = time.monotonic()
    _run_tasks(ray, _infer_task, tasks(), workers, args.threads_per_worker, args.retries,
               on_results, on_lost)
    # Each bag whose clouds are all done: labels.mcap and latency.csv, in bag order.
    b = _native()
    for inp, (rel, topic, n) in bags.items():
        if manifest.done((inp, "bag")):
            continue
        missing = [i for i in range(n) if not (manifest.done((inp, i))
                                                and part_path(inp, i).is_file())]
        if missing:
            manifest.record((inp, "bag"), "failed", (),
                            f"{len(missing)} of {n} clouds failed (first: {missing[0]}); "
                            "labels.mcap and latency.csv not written")
            stats["failed"] += 1
            continue
        w = b.BagOutputs(out / rel, topic)
        for i in range(n):
            w.write(*pickle.loads(part_path(inp, i).read_bytes()))
        w.finish()
        manifest.record((inp, "bag"), "done", [f"{rel}/labels.mcap", f"{rel}/latency.csv"])
        shutil.rmtree(parts_root / rel, ignore_errors=True)
    progress.show(final=True)
    manifest.close()
    wall = time.monotonic() - t0
    ran = len(stats["seconds"])
    print(f"trav-batch infer: {total} items: {ran} done in {wall:.1f} s "
          f"({ran / wall if wall > 0 else 0.0:.2f} items/s on {workers} workers x "
          f"{args.threads_per_worker} threads), {progress.skipped} done before, "
          f"{stats['failed']} failed; manifest {out / 'manifest.jsonl'}")
    if owned:
        ray.shutdown()
    return EXIT_FAILED_ITEMS if stats["failed"] else 0


def _eval(args, rest):
    b = _native()
    job = b.EvalJob(list(rest))
    out = Path(job.out)
    out.mkdir(parents=True, exist_ok=True)
    ray, workers, owned = _start_ray(args)
    spool = out / ".trav-batch" / "spool"
    manifest = Manifest(out / "manifest.jsonl", out)
    scans = [str(s) for s in job.scans()]
    progress = Progress(len(scans), "scans", not args.no_progress)
    model = _ship_model(ray, rest, ["--model", "--calib"], default_if_absent=True)
    excluded, failed = [], 0
    counted = set()
    t0 = time.monotonic()
    for _round in range(len(scans) + 1):
        todo = []
        for index, angles, names in job.needs(excluded):
            key = (scans[index], None)
            r = manifest.last.get(key)
            have = manifest.done(key) and set(names) <= set(
                Path(o).name for o in r.get("outputs", []))
            if have:
                if index not in counted:
                    counted.add(index)
                    progress.add(done=1, skipped=1)
                continue
            todo.append((index, scans[index], angles))
        if not todo:
            break
        step = args.batch or args.threads_per_worker
        tasks = [(todo[i:i + step], rest, model, _task_opts(args))
                 for i in range(0, len(todo), step)]

        def on_results(results):
            nonlocal failed
            for r in results:
                key = tuple(r["key"])
                if r["status"] == "done":
                    digests = {}
                    for name, data in r["files"].items():
                        rel = str(Path(".trav-batch/spool") / name)
                        _write_atomic(out / rel, data)
                        digests[rel] = hashlib.sha256(data).hexdigest()
                    manifest.record(key, "done", list(digests), None, r.get("seconds"), None,
                                    r.get("cpu"), r.get("host"), digests)
                    if r["index"] not in counted:
                        counted.add(r["index"])
                        progress.add(done=1)
                else:
                    manifest.record(key, "failed", (), r.get("error"), r.get("seconds"), None,
                                    r.get("cpu"), r.get("host"))
                    excluded.append(r["index"])
                    failed += 1
                    progress.add(failed=1)

        def on_lost(task, err):
            nonlocal failed
            for index, scan, _angles in task[0]:
                manifest.record((scan, None), "failed", (), err)
                excluded.append(index)
                failed += 1
                progress.add(failed=1)

        _run_tasks(ray, _eval_task, tasks, workers, args.threads_per_worker, args.retries,
                   on_results, on_lost)
    progress.show(final=True)
    manifest.close()
    if owned:
        ray.shutdown()
    t1 = time.monotonic()
    done = job.finish(spool, sorted(set(excluded)))
    for engine, mean, pooled in done["f1"]:
        print(f"{engine}: F1 {mean:.4f} per-scan mean, {pooled:.4f} pooled")
    print(f"trav-batch eval: {done['scans']} scans evaluated, {failed} failed: networks "
          f"{t1 - t0:.1f} s on {workers} workers, evaluation {time.monotonic() - t1:.1f} s "
          f"here; wrote {len(done['files'])} files under {out}; manifest "
          f"{out / 'manifest.jsonl'}")
    return EXIT_FAILED_ITEMS if failed else 0


def main(argv=None):
    """The `trav-batch` command; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args, rest = _parser().parse_known_args(argv)
    if args.threads_per_worker < 1 or (args.workers is not None and args.workers < 1):
        raise SystemExit("trav-batch: --workers and --threads-per-worker must be >= 1")
    rest = [str(r) for r in rest]
    try:
        if args.command == "infer":
            rest = _replace_option(rest, "--threads", args.threads_per_worker)
            return _infer(args, rest)
        return _eval(args, rest)
    except RuntimeError as e:  # trav's errors (bad options, an unloadable model, ...)
        print(f"trav-batch: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
