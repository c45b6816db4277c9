"""PointCloud2 messages of the bundled scans as LiDAR drivers publish them (for the benchmarks).

- HDL-64 (KITTI): an unordered cloud of x, y, z, intensity float32, point_step 16 (the
  Velodyne driver's layout).
- Ouster OS1-64: an organised 64 x 1024 cloud in ouster_ros's 48-byte point layout (x, y, z,
  intensity, t, reflectivity, ring, ambient, range), no-return slots as (0, 0, 0).
"""

from pathlib import Path

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField

REPO = Path(__file__).resolve().parents[2]
KITTI = REPO / "data/semantickitti/sequences/00/velodyne/000000.bin"
OUSTER = REPO / "data/ouster/os1-64_frame0.bin"

F32, U32, U16, U8 = PointField.FLOAT32, PointField.UINT32, PointField.UINT16, PointField.UINT8


def rows(path):
    return np.fromfile(path, dtype="<f4").reshape(-1, 4).copy()


def hdl64(stamp=0):
    a = rows(KITTI)
    m = PointCloud2()
    m.header.stamp.sec = stamp
    m.header.frame_id = "velodyne"
    m.height, m.width = 1, len(a)
    m.fields = [PointField(name=n, offset=4 * i, datatype=F32, count=1)
                for i, n in enumerate(("x", "y", "z", "intensity"))]
    m.is_bigendian, m.point_step, m.row_step = False, 16, 16 * len(a)
    m.data = a.astype("<f4").tobytes()
    m.is_dense = False
    return m, a


def os1_64(stamp=0):
    a = rows(OUSTER)
    dt = np.dtype({
        "names": ["x", "y", "z", "intensity", "t", "reflectivity", "ring", "ambient", "range"],
        "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<u2", "<u2", "<u4"],
        "offsets": [0, 4, 8, 16, 20, 24, 26, 28, 32],
        "itemsize": 48,
    })
    rec = np.zeros(len(a), dtype=dt)
    for i, n in enumerate("xyz"):
        rec[n] = a[:, i]
    rec["intensity"] = a[:, 3]
    rec["ring"] = np.arange(len(a)) // 1024
    m = PointCloud2()
    m.header.stamp.sec = stamp
    m.header.frame_id = "os_sensor"
    m.height, m.width = 64, len(a) // 64
    kinds = {"<f4": F32, "<u4": U32, "<u2": U16}
    m.fields = [PointField(name=n, offset=dt.fields[n][1], datatype=kinds[dt.fields[n][0].str],
                           count=1) for n in dt.names]
    m.is_bigendian, m.point_step, m.row_step = False, 48, 48 * m.width
    m.data = rec.tobytes()
    m.is_dense = False
    return m, a
