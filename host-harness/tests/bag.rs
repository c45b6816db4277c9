//! `trav infer BAG.mcap --topic T --out DIR` against `trav infer SCAN` (the real binary both
//! times): bags written here from the bundled scans, one PointCloud2 layout per message
//! (KITTI-style little-endian, big-endian data in big-endian CDR with padding, an ordered
//! cloud with row padding and extra fields, NaN points with `is_dense` false and float64
//! coordinates), then per-message probabilities compared bit for bit with the single-scan
//! run on the same points, and labels.mcap / latency.csv checked.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test code: fail loudly

use std::path::{Path, PathBuf};
use std::process::Command;
use trav_core::Point;
use trav_host::io::bag::{self, BagWriter};
use trav_host::io::ros2::{self, Header, PointCloud2, Values};
use trav_host::io::scan::{bin_bytes, read_bin};

/// Points per message: crops keep the test fast (and the debug build usable).
const CROP: usize = 20_000;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trav-bag-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn trav(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_trav"))
        .args(args)
        .output()
        .unwrap()
}

fn crop(rel: &str) -> (Vec<Point>, Vec<f32>) {
    let s = read_bin(&repo().join(rel)).unwrap();
    let n = CROP.min(s.points.len());
    (s.points[..n].to_vec(), s.intensity.unwrap()[..n].to_vec())
}

fn header(i: i32, frame: &str) -> Header {
    Header {
        sec: 1_700_000_000 + i,
        nanosec: 1000 * i as u32,
        frame_id: frame.into(),
    }
}

fn col(p: &[Point], f: fn(&Point) -> f32) -> Vec<f32> {
    p.iter().map(f).collect()
}

/// A KITTI-style cloud: x, y, z, intensity float32 little-endian, point_step 16.
fn plain(p: &[Point], w: &[f32]) -> PointCloud2 {
    let mut c = PointCloud2::unordered(header(0, "velodyne"), p.len(), false).unwrap();
    c.add_field("x", Values::F32(&col(p, |q| q.x)), 0).unwrap();
    c.add_field("y", Values::F32(&col(p, |q| q.y)), 0).unwrap();
    c.add_field("z", Values::F32(&col(p, |q| q.z)), 0).unwrap();
    c.add_field("intensity", Values::F32(w), 0).unwrap();
    c
}

/// Big-endian data, intensity first, a gap before x, a ring and a time field, records
/// padded to 48 bytes; an ordered cloud (2 rows) with 8 bytes of padding after each row.
fn big_endian_padded(p: &[Point], w: &[f32]) -> PointCloud2 {
    let n = p.len();
    let mut c = PointCloud2::unordered(header(1, "os1_lidar"), n, true).unwrap();
    c.add_field("intensity", Values::F32(w), 0).unwrap();
    c.add_field("x", Values::F32(&col(p, |q| q.x)), 4).unwrap();
    c.add_field("y", Values::F32(&col(p, |q| q.y)), 0).unwrap();
    c.add_field("z", Values::F32(&col(p, |q| q.z)), 0).unwrap();
    let ring: Vec<u16> = (0..n).map(|i| (i % 64) as u16).collect();
    c.add_field("ring", Values::U16(&ring), 0).unwrap();
    let t: Vec<u32> = (0..n).map(|i| i as u32 * 10).collect();
    c.add_field("t", Values::U32(&t), 2).unwrap();
    assert!(n.is_multiple_of(2));
    (c.height, c.width, c.row_step) = (2, (n / 2) as u32, (n / 2) as u32 * c.point_step);
    c.pad(48, 8).unwrap();
    c
}

/// NaN points spliced in (is_dense false), z before y before x, x and y as float64.
fn with_nans(p: &[Point]) -> (Vec<Point>, PointCloud2) {
    let mut q = Vec::with_capacity(p.len() + p.len() / 7);
    for (i, &pt) in p.iter().enumerate() {
        if i % 7 == 3 {
            q.push(Point::new(f32::NAN, f32::NAN, f32::NAN));
        }
        q.push(pt);
    }
    let mut c = PointCloud2::unordered(header(2, "lidar"), q.len(), false).unwrap();
    c.add_field("z", Values::F32(&col(&q, |a| a.z)), 0).unwrap();
    let y: Vec<f64> = q.iter().map(|a| f64::from(a.y)).collect();
    c.add_field("y", Values::F64(&y), 0).unwrap();
    let x: Vec<f64> = q.iter().map(|a| f64::from(a.x)).collect();
    c.add_field("x", Values::F64(&x), 0).unwrap();
    c.is_dense = false;
    (q, c)
}

struct Frame {
    points: Vec<Point>,
    cloud: PointCloud2,
    cdr_big: bool,
}

fn frames() -> Vec<Frame> {
    let (k, kw) = crop("data/semantickitti/sequences/00/velodyne/000000.bin");
    let (r, rw) = crop("data/rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin");
    let (o, _) = crop("data/ouster/os1-64_frame0.bin");
    let (oq, oc) = with_nans(&o);
    vec![
        Frame {
            cloud: plain(&k, &kw),
            points: k,
            cdr_big: false,
        },
        Frame {
            cloud: big_endian_padded(&r, &rw),
            points: r,
            cdr_big: true,
        },
        Frame {
            points: oq,
            cloud: oc,
            cdr_big: false,
        },
    ]
}

/// Writes the bag: the frames on `/points`, interleaved with an IMU topic and a second cloud
/// topic.
fn write_bag(path: &Path, frames: &[Frame]) {
    let mut w = BagWriter::create(path).unwrap();
    let pc = w
        .channel("/points", ros2::POINTCLOUD2, &ros2::pointcloud2_schema())
        .unwrap();
    let imu = w
        .channel("/imu", "sensor_msgs/msg/Imu", "float64 x")
        .unwrap();
    let other = w
        .channel(
            "/lidar_2/points",
            ros2::POINTCLOUD2,
            &ros2::pointcloud2_schema(),
        )
        .unwrap();
    for (i, f) in frames.iter().enumerate() {
        let t = 1_000_000_000 * (i as u64 + 1);
        w.write(imu, t - 5, t - 5, &[0, 1, 0, 0]).unwrap();
        w.write(pc, t, t + 1, &f.cloud.to_cdr(f.cdr_big)).unwrap();
    }
    w.write(other, 10, 10, &frames[0].cloud.to_cdr(false))
        .unwrap();
    w.finish().unwrap();
}

#[test]
fn bag_probabilities_equal_single_scan_inference_for_every_layout() {
    let dir = tmp("layouts");
    let frames = frames();
    // The clouds decode to the points they were made from.
    for f in &frames {
        let back = PointCloud2::from_cdr(&f.cloud.to_cdr(f.cdr_big))
            .unwrap()
            .points()
            .unwrap();
        assert_eq!(back.len(), f.points.len());
        assert!(back.iter().zip(&f.points).all(|(a, b)| {
            [a.x, a.y, a.z].map(f32::to_bits) == [b.x, b.y, b.z].map(f32::to_bits)
        }));
    }
    let bag_path = dir.join("drive.mcap");
    write_bag(&bag_path, &frames);
    let out = dir.join("out");
    let o = trav(&[
        "infer",
        bag_path.to_str().unwrap(),
        "--topic",
        "/points",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("/points: 3 clouds"), "{stdout}");

    let mut probs = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        // The same points as one scan file, through `trav infer`.
        let scan = dir.join(format!("scan{i}.bin"));
        std::fs::write(&scan, bin_bytes(&f.points, None)).unwrap();
        let single = dir.join(format!("single{i}"));
        let s = trav(&[
            "infer",
            scan.to_str().unwrap(),
            "--out",
            single.to_str().unwrap(),
        ]);
        assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
        let want = std::fs::read(single.with_extension("npy")).unwrap();
        let got = std::fs::read(out.join(format!("{i:06}.npy"))).unwrap();
        assert_eq!(
            got, want,
            "message {i}: probabilities differ from `trav infer`"
        );
        let a = trav_host::io::npy::parse(&got).unwrap().to_f32().unwrap();
        let kept = a.iter().filter(|p| !p.is_nan()).count();
        // (Ouster frames hold many no-return slots.)
        assert!(
            kept > f.points.len() / 5,
            "message {i}: only {kept} points kept"
        );
        if i == 2 {
            assert!(
                a.iter()
                    .enumerate()
                    .all(|(j, p)| !f.points[j].x.is_nan() || p.is_nan())
            );
        }
        probs.push(a);
    }
    assert!(!out.join("000003.npy").exists());

    // labels.mcap: per frame, the cloud with the probabilities and labels, and the grid.
    let msgs: Vec<_> = bag::messages(&out.join("labels.mcap"))
        .unwrap()
        .map(|m| m.unwrap())
        .collect();
    let topics: Vec<&str> = msgs.iter().map(|m| m.channel.topic.as_str()).collect();
    assert_eq!(
        topics,
        ["/points/traversability", "/points/occupancy_grid"].repeat(3)
    );
    for (i, f) in frames.iter().enumerate() {
        let (c, g) = (&msgs[2 * i], &msgs[2 * i + 1]);
        assert_eq!(c.log_time, 1_000_000_000 * (i as u64 + 1));
        assert_eq!((g.log_time, g.publish_time), (c.log_time, c.publish_time));
        assert_eq!(c.channel.schema.as_ref().unwrap().name, ros2::POINTCLOUD2);
        assert_eq!(
            g.channel.schema.as_ref().unwrap().name,
            ros2::OCCUPANCY_GRID
        );
        let cloud = PointCloud2::from_cdr(&c.data).unwrap();
        assert_eq!(cloud.header, f.cloud.header);
        assert_eq!((cloud.height, cloud.width), (f.cloud.height, f.cloud.width));
        assert_eq!(cloud.is_bigendian, f.cloud.is_bigendian);
        let pts = cloud.points().unwrap();
        assert!(
            pts.iter()
                .zip(&f.points)
                .all(|(a, b)| a.x.to_bits() == b.x.to_bits())
        );
        // The appended fields read back as the .npy's probabilities, labels by threshold.
        let tf = cloud
            .fields
            .iter()
            .find(|x| x.name == "traversability")
            .unwrap();
        let lf = cloud.fields.iter().find(|x| x.name == "label").unwrap();
        assert_eq!((tf.datatype, lf.datatype), (ros2::FLOAT32, ros2::UINT8));
        for (j, want) in probs[i].iter().enumerate() {
            let rec = &cloud.data[j * cloud.point_step as usize..][..cloud.point_step as usize];
            let b: [u8; 4] = rec[tf.offset as usize..][..4].try_into().unwrap();
            let p = if cloud.is_bigendian {
                f32::from_be_bytes(b)
            } else {
                f32::from_le_bytes(b)
            };
            assert_eq!(p.to_bits(), want.to_bits(), "message {i} point {j}");
            let l = rec[lf.offset as usize];
            assert_eq!(l == 255, want.is_nan(), "message {i} point {j}");
        }
        // The grid: a 460 x 460 nav_msgs/OccupancyGrid at 0.2 m, stamped as the cloud; the
        // frame's points made known cells.
        let grid = &g.data[g.data.len() - 460 * 460..];
        let len_at = g.data.len() - 460 * 460 - 4;
        assert_eq!(
            u32::from_le_bytes(g.data[len_at..len_at + 4].try_into().unwrap()),
            460 * 460
        );
        let known = grid.iter().filter(|&&v| v as i8 != -1).count();
        assert!(known > 100, "message {i}: {known} known cells");
        assert!(grid.iter().all(|&v| v as i8 == -1 || v <= 100));
        let sec = i32::from_le_bytes(g.data[4..8].try_into().unwrap());
        assert_eq!(sec, f.cloud.header.sec);
    }

    // latency.csv: a header and one row per message with its point count.
    let csv = std::fs::read_to_string(out.join("latency.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 4, "{csv}");
    assert!(rows[0].starts_with("index,log_time_ns,stamp_sec"));
    for (i, f) in frames.iter().enumerate() {
        let c: Vec<&str> = rows[i + 1].split(',').collect();
        assert_eq!(c[0], i.to_string());
        assert_eq!(c[4], f.points.len().to_string());
        assert!(c[11].parse::<f64>().unwrap() > 0.0);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn missing_topic_names_the_pointcloud2_topics() {
    let dir = tmp("missing");
    let (k, kw) = crop("data/semantickitti/sequences/00/velodyne/000001.bin");
    let f = Frame {
        cloud: plain(&k[..2000], &kw[..2000]),
        points: Vec::new(),
        cdr_big: false,
    };
    let bag_path = dir.join("b.mcap");
    write_bag(&bag_path, std::slice::from_ref(&f));
    let b = bag_path.to_str().unwrap();
    let out = dir.join("out");
    let o = trav(&[
        "infer",
        b,
        "--topic",
        "/velodyne",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("topic `/velodyne` is not in"), "{e}");
    assert!(
        e.contains("/lidar_2/points (1 messages), /points (1 messages)"),
        "{e}"
    );
    assert!(!e.contains("/imu"), "{e}");
    assert!(!out.exists(), "no output for a failed run");
    let o = trav(&[
        "infer",
        b,
        "--topic",
        "/imu",
        "--out",
        out.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && e.contains("sensor_msgs/msg/Imu"),
        "{e}"
    );
    let o = trav(&["infer", b, "--out", out.to_str().unwrap()]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("give --topic"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn float_engine_bag_equals_float_infer() {
    let dir = tmp("float");
    let (k, kw) = crop("data/semantickitti/sequences/00/velodyne/000002.bin");
    let (k, kw) = (&k[..4000], &kw[..4000]);
    let f = Frame {
        cloud: big_endian_padded(k, kw),
        points: k.to_vec(),
        cdr_big: true,
    };
    let bag_path = dir.join("f.mcap");
    write_bag(&bag_path, std::slice::from_ref(&f));
    let (b, out) = (bag_path.to_str().unwrap(), dir.join("out"));
    let o = trav(&[
        "infer",
        b,
        "--topic",
        "/points",
        "--engine",
        "float",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let scan = dir.join("scan.bin");
    std::fs::write(&scan, bin_bytes(&f.points, None)).unwrap();
    let single = dir.join("single");
    let s = trav(&[
        "infer",
        scan.to_str().unwrap(),
        "--engine",
        "float",
        "--out",
        single.to_str().unwrap(),
    ]);
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    assert_eq!(
        std::fs::read(out.join("000000.npy")).unwrap(),
        std::fs::read(single.with_extension("npy")).unwrap()
    );
    // A bag's grids go to labels.mcap, not to a --grid map.
    let o = trav(&[
        "infer",
        b,
        "--topic",
        "/points",
        "--grid",
        "m",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("labels.mcap"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bag cut off mid-recording (no footer, a partial chunk: a robot lost power) gives every
/// complete cloud before the cut and says where it ends, instead of `Bad magic number`.
#[test]
fn a_cut_bag_processes_every_complete_cloud_and_reports_the_cut() {
    let dir = tmp("cut");
    let s = read_bin(&repo().join("data/ouster/os1-64_frame0.bin")).unwrap();
    let w = s.intensity.unwrap();
    // Whole Ouster frames (65,536 records, 1 MiB each): one chunk per cloud, as recorded.
    let frames: Vec<Frame> = (0..3)
        .map(|_| Frame {
            cloud: plain(&s.points, &w),
            points: Vec::new(),
            cdr_big: false,
        })
        .collect();
    let full = dir.join("full.mcap");
    write_bag(&full, &frames);
    let bytes = std::fs::read(&full).unwrap();
    // Cut in the middle of the third cloud's chunk (summary and footer lost with it).
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let third = &summary.chunk_indexes[2];
    let keep = third.chunk_start_offset + third.chunk_length / 2;
    let cut = dir.join("cut.mcap");
    std::fs::write(&cut, &bytes[..keep as usize]).unwrap();
    let out = dir.join("out");
    let o = trav(&[
        "infer",
        cut.to_str().unwrap(),
        "--topic",
        "/points",
        "--out",
        out.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(e.contains("cut off after"), "{e}");
    let n = std::fs::read_dir(&out)
        .unwrap()
        .filter(|f| {
            f.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "npy")
        })
        .count();
    assert_eq!(n, 2, "the two complete clouds before the cut: {e}");
    // The first one equals the full bag's first one.
    let full_out = dir.join("full_out");
    let o = trav(&[
        "infer",
        full.to_str().unwrap(),
        "--topic",
        "/points",
        "--out",
        full_out.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    assert_eq!(
        std::fs::read(out.join("000000.npy")).unwrap(),
        std::fs::read(full_out.join("000000.npy")).unwrap()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
