"""Training data: scans in the SemanticKITTI layout, features from the Rust preprocessing
(`trav features`), labels mapped to traversable / not / ignored by the repo's label maps
(data/labels/<dataset>.toml), and augmentations that leave the features valid.

The features (n_z, Z) are computed once per scan by the same Rust code the robot runs, so
training and deployment see the same inputs. Every augmentation here acts on coordinates
only: rotation about z and mirroring leave n_z and Z unchanged exactly, uniform scaling
leaves both unchanged (Z is min-max normalised, n_z is a unit normal's z), and point dropout
and small jitter perturb them negligibly.
"""

import glob
import os
import subprocess
import tomllib

import numpy as np

REPO = os.path.abspath(os.path.join(os.path.dirname(__file__), "..", ".."))
CACHE = os.path.join(REPO, "target", "train-cache")


def trav_bin():
    b = os.environ.get("TRAV_BIN") or os.path.join(REPO, "target", "release", "trav")
    if not os.path.exists(b):
        subprocess.run(["cargo", "build", "--release", "-p", "trav-host", "--bin", "trav"],
                       cwd=REPO, check=True)
    return b


def _label_doc(dataset):
    files = {"semantickitti": "semantic-kitti", "kitti": "semantic-kitti", "rellis": "rellis3d"}
    path = os.path.join(REPO, "data", "labels", f"{files.get(dataset, dataset)}.toml")
    with open(path, "rb") as f:
        return tomllib.load(f)


def label_map(dataset):
    """raw semantic id -> 1 traversable, 0 not, -1 ignored (ids absent from the file too)."""
    lut = np.full(1 << 16, -1, dtype=np.int8)
    for k, v in _label_doc(dataset)["labels"].items():
        lut[int(k)] = {"traversable": 1, "not_traversable": 0, "ignored": -1}[v["class"]]
    return lut


def class_weights(dataset, weights):
    """raw semantic id -> loss weight: `weights` (class name -> weight, the label map's
    names) for the ids of those names, 1 for every other id. A name no dataset knows is an
    error in the caller (`train.py --class-weight` checks it over every training dataset)."""
    lut = np.ones(1 << 16, dtype=np.float32)
    for k, v in _label_doc(dataset)["labels"].items():
        if v["name"] in weights:
            lut[int(k)] = weights[v["name"]]
    return lut


def class_names(dataset):
    """The class names of a dataset's label map."""
    return {v["name"] for v in _label_doc(dataset)["labels"].values()}


LAYOUTS = (("velodyne", "labels"),
           ("os1_cloud_node_kitti_bin", "os1_cloud_node_semantickitti_label_id"))


def label_path(scan):
    """The .label file beside a scan .bin in the SemanticKITTI or RELLIS-3D layout."""
    for vel, lab in LAYOUTS:
        scan = scan.replace(os.sep + vel + os.sep, os.sep + lab + os.sep)
    return scan[:-4] + ".label"


def dataset_of(scan):
    """The label map a scan's path implies (RELLIS-3D's layout, else SemanticKITTI)."""
    return "rellis3d" if "os1_cloud_node_kitti_bin" in scan or "rellis" in scan else "semantickitti"


def find_scans(root, dataset, sequences=None):
    """(scan .bin, .label) pairs in the SemanticKITTI layout (sequences/NN/velodyne,
    labels) or RELLIS-3D's (NN/os1_cloud_node_kitti_bin, os1_cloud_node_semantickitti_label_id)."""
    out = []
    pats = [("sequences/*/velodyne/*.bin", "velodyne", "labels"),
            ("*/os1_cloud_node_kitti_bin/*.bin", "os1_cloud_node_kitti_bin",
             "os1_cloud_node_semantickitti_label_id")]
    for pat, vel, lab in pats:
        for b in sorted(glob.glob(os.path.join(root, pat))):
            seq = b.split(os.sep)[-3]
            if sequences and seq not in sequences:
                continue
            lbl = label_path(b)
            if os.path.exists(lbl):
                out.append((b, lbl, dataset))
    return out


def features(scan, crop=45.0):
    """N_input x 2 float32 features from `trav features` (NaN rows = dropped), cached."""
    os.makedirs(CACHE, exist_ok=True)
    st = os.stat(scan)
    key = f"{os.path.abspath(scan)}:{st.st_size}:{int(st.st_mtime)}:{crop}".encode()
    import hashlib
    out = os.path.join(CACHE, hashlib.sha256(key).hexdigest()[:20] + ".npy")
    if not os.path.exists(out):
        subprocess.run([trav_bin(), "features", scan, "--out", out, "--crop", str(crop)],
                       check=True, stdout=subprocess.DEVNULL)
    return np.load(out)


def sequence_of(scan):
    """The sequence (drive) a scan belongs to: the folder above velodyne/ (or RELLIS-3D's
    os1_cloud_node_kitti_bin/)."""
    return os.path.abspath(scan).split(os.sep)[-3]


def scan_name(scan, dataset):
    """dataset/sequence/frame, independent of where the dataset lies."""
    return f"{dataset}/{sequence_of(scan)}/{os.path.splitext(os.path.basename(scan))[0]}"


class Scan:
    """One labelled scan, kept points only: xyz (float32), feats (float32), target (int8:
    1 traversable, 0 not, -1 ignored), semantic (the raw class id, uint16)."""

    def __init__(self, scan, label, dataset):
        raw = np.fromfile(scan, dtype="<f4").reshape(-1, 4)
        f = features(scan)
        keep = ~np.isnan(f[:, 0])
        lab = np.fromfile(label, dtype="<u4") & 0xFFFF
        assert lab.shape[0] == raw.shape[0], (scan, label)
        self.name = scan_name(scan, dataset)
        self.path = os.path.relpath(scan, REPO)
        self.dataset = dataset
        self.group = f"{dataset}/{sequence_of(scan)}"
        self.xyz = raw[keep, :3].copy()
        self.feats = f[keep].astype(np.float32)
        self.target = label_map(dataset)[lab[keep]]
        self.semantic = lab[keep].astype(np.uint16)


def augment(xyz, feats, target, rng, dropout=0.1, jitter=0.01, scale=(0.95, 1.05), box=0.0,
            z_range=0.0, far_boxes=0.0):
    """Rotation about z, mirroring in x/y, uniform scaling, point dropout, jitter, and
    (box > 0) a random box x box metre window around a random kept point, which keeps
    CPU training affordable without changing what the network sees per voxel.

    z_range > 0 changes the feature Z as another scan's z extent would: Z is min-max
    normalised over the scan, so a different mounting height alone leaves it unchanged, but
    a different scene (a taller tree, a lower road ahead, the crop reaching a slope) moves
    z_min and z_max, which maps Z to a * Z + b. a is drawn log-uniform in
    [1 / (1 + z_range), 1 + z_range] and b uniform in [-z_range / 4, z_range / 4] (the
    sensor-height shift of issue 26 in the form this feature can see).

    far_boxes is the share of windows whose centre is drawn with probability proportional
    to the squared range (uniform over area) instead of uniform over points: points are
    dense near the sensor, so point-uniform windows rarely show the far sparse rings."""
    a = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(a), np.sin(a)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    if rng.random() < 0.5:
        R = R @ np.diag([-1, 1, 1])
    if rng.random() < 0.5:
        R = R @ np.diag([1, -1, 1])
    p = xyz.astype(np.float64) @ R.T * rng.uniform(*scale)
    p += rng.normal(0, jitter, p.shape)
    keep = rng.random(p.shape[0]) >= rng.uniform(0, dropout)
    if box > 0:
        if far_boxes > 0 and rng.random() < far_boxes:
            w = np.einsum("ij,ij->i", p[:, :2], p[:, :2])
            c = p[rng.choice(p.shape[0], p=w / w.sum())] if w.sum() > 0 else p[rng.integers(0, p.shape[0])]
        else:
            c = p[rng.integers(0, p.shape[0])]
        keep &= (np.abs(p[:, 0] - c[0]) < box / 2) & (np.abs(p[:, 1] - c[1]) < box / 2)
    f = feats[keep]
    if z_range > 0:
        gain = np.exp(rng.uniform(-np.log1p(z_range), np.log1p(z_range)))
        f = f.copy()
        f[:, 1] = (f[:, 1] * gain + rng.uniform(-z_range / 4, z_range / 4)).astype(np.float32)
    return p[keep], f, target[keep]
