//! Scan, label and dataset readers of `trav_host::io` on the bundled real scans and on small
//! fixtures (`tests/fixtures/io/`: hand-written files and files written by Open3D 0.20 with
//! `gen_open3d.py`).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use trav_core::Point;
use trav_host::io::Scan;
use trav_host::io::dataset::{Layout, SequenceFilter, walk};
use trav_host::io::labels::{Class, LabelMap};
use trav_host::io::pcd::{parse_pcd, pcd_bytes, read_pcd, write_pcd};
use trav_host::io::ply::{PlyColumn, parse_ply, ply_bytes, read_ply, write_ply};
use trav_host::io::scan::{bin_bytes, read_bin, read_labels, read_scan, read_scan_with_labels};
use trav_tests::{data, fixture, repo_root};

const KITTI_0: &str = "semantickitti/sequences/00/velodyne/000000.bin";
const RELLIS_104: &str = "rellis3d/00000/os1_cloud_node_kitti_bin/000104.bin";
const OUSTER_64: &str = "ouster/os1-64_frame0.bin";

/// A fresh, empty folder under the system temp dir for this test.
fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("trav-io-readers-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn distinct(labels: &[u32]) -> BTreeSet<u32> {
    labels.iter().copied().collect()
}

// ---------------------------------------------------------------- bundled real scans

#[test]
fn kitti_scan_reads_with_its_labels_found_automatically() {
    let s = read_scan(&data(KITTI_0)).unwrap();
    assert_eq!(s.len(), 124_668);
    assert_eq!(s.intensity.as_ref().map(Vec::len), Some(124_668));
    let labels = s
        .labels
        .as_ref()
        .expect("labels found from the SemanticKITTI layout");
    assert_eq!(labels.len(), 124_668);
    let want: BTreeSet<u32> = [
        0, 1, 10, 40, 44, 48, 50, 51, 52, 60, 70, 71, 72, 80, 81, 99, 255,
    ]
    .into_iter()
    .collect();
    assert_eq!(distinct(labels), want, "SOURCES.md lists these ids");
    assert_eq!(s.no_return_count(), 0, "Velodyne scans have no zero slots");
    assert_eq!(s.non_finite_count(), 0);
    // intensities of KITTI are reflectances in [0, 1]
    assert!(
        s.intensity
            .unwrap()
            .iter()
            .all(|&v| (0.0..=1.0).contains(&v))
    );
    // the same file without the automatic lookup
    assert_eq!(read_bin(&data(KITTI_0)).unwrap().labels, None);
}

#[test]
fn all_bundled_kitti_frames_have_their_point_counts() {
    for (frame, n) in [
        ("000000", 124_668),
        ("000001", 124_605),
        ("000002", 124_478),
    ] {
        let s = read_scan(&data(&format!(
            "semantickitti/sequences/00/velodyne/{frame}.bin"
        )))
        .unwrap();
        assert_eq!(s.len(), n, "frame {frame}");
        assert_eq!(s.labels.map(|l| l.len()), Some(n), "frame {frame}");
    }
}

#[test]
fn rellis_scan_keeps_every_slot_and_finds_its_labels() {
    let s = read_scan(&data(RELLIS_104)).unwrap();
    assert_eq!(
        s.len(),
        131_072,
        "64 x 2048 slots, none dropped by the reader"
    );
    assert_eq!(s.return_count(), 77_708);
    assert_eq!(s.no_return_count() + s.non_finite_count(), 131_072 - 77_708);
    let labels = s
        .labels
        .as_ref()
        .expect("labels found from the RELLIS-3D layout");
    let want: BTreeSet<u32> = [0, 3, 4, 17, 18, 19, 23, 31, 33].into_iter().collect();
    assert_eq!(distinct(labels), want);
    // slots stay in file order: the first no-return slot is still at its index
    let first_zero = s.points.iter().position(Point::is_no_return).unwrap();
    let raw = std::fs::read(data(RELLIS_104)).unwrap();
    let row = &raw[first_zero * 16..first_zero * 16 + 12];
    assert!(
        row.chunks(4)
            .all(|c| f32::from_le_bytes(c.try_into().unwrap()) == 0.0)
    );
    assert!(first_zero > 0 && !s.points[first_zero - 1].is_no_return() || first_zero == 0);
}

#[test]
fn ouster_scan_counts_no_return_slots() {
    let s = read_scan(&data(OUSTER_64)).unwrap();
    assert_eq!(s.len(), 65_536, "1024 x 64 slots");
    assert_eq!(s.no_return_count(), 65_536 - 16_749);
    assert_eq!(s.return_count(), 16_749);
    assert_eq!(s.labels, None, "no label file beside it");
}

// ---------------------------------------------------------------- label maps

/// The `labels:` section of a dataset yaml: id -> name (a line parser; the files are simple).
fn yaml_labels(path: &Path) -> BTreeMap<u32, String> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = BTreeMap::new();
    let mut inside = false;
    for line in text.lines() {
        if line.starts_with("labels:") {
            inside = true;
            continue;
        }
        if inside {
            if !line.starts_with(' ') {
                break;
            }
            let (id, name) = line.split_once(':').unwrap();
            let name = name.split('#').next().unwrap().trim().trim_matches('"');
            out.insert(id.trim().parse::<u32>().unwrap(), name.to_string());
        }
    }
    assert!(out.len() >= 10, "parsed {path:?}");
    out
}

#[test]
fn every_map_covers_exactly_the_ids_of_its_yaml() {
    for (dataset, yaml) in [
        ("semantickitti", "config/semantic-kitti.yaml"),
        ("rellis3d", "config/rellis.yaml"),
        ("semanticusl", "config/semanticusl.yaml"),
    ] {
        let map = LabelMap::for_dataset(dataset).unwrap();
        let want = yaml_labels(&data(yaml));
        let ids: Vec<u32> = map.ids().collect();
        assert_eq!(ids, want.keys().copied().collect::<Vec<_>>(), "{dataset}");
        for (id, name) in &want {
            assert_eq!(map.name(*id), Some(name.as_str()), "{dataset} id {id}");
            assert!(map.lookup(*id).is_some());
        }
        // the bundled copy equals the file in data/labels
        let file = repo_root().join("data/labels").join(match dataset {
            "semantickitti" => "semantic-kitti.toml",
            "rellis3d" => "rellis3d.toml",
            _ => "semanticusl.toml",
        });
        assert_eq!(LabelMap::from_file(&file).unwrap(), map);
        assert_eq!(map.dataset(), dataset);
    }
}

#[test]
fn maps_follow_reference_section_5() {
    use Class::*;
    let k = LabelMap::for_dataset("semantickitti").unwrap();
    for (id, c) in [
        (0, Ignored),
        (1, Ignored),
        (10, NotTraversable),
        (30, NotTraversable),
        (40, Traversable),
        (44, Traversable),
        (48, Traversable),
        (49, Traversable),
        (50, NotTraversable),
        (51, NotTraversable),
        (60, Traversable),
        (70, NotTraversable),
        (71, NotTraversable),
        (72, Traversable),
        (80, NotTraversable),
        (81, NotTraversable),
        (99, NotTraversable),
    ] {
        assert_eq!(k.classify(id), c, "kitti {id}");
    }
    // moving classes map like their static counterparts
    for (moving, fixed) in [
        (252, 10),
        (253, 31),
        (254, 30),
        (255, 32),
        (256, 16),
        (257, 13),
        (258, 18),
        (259, 20),
    ] {
        assert_eq!(k.classify(moving), k.classify(fixed));
    }
    let r = LabelMap::for_dataset("rellis3d").unwrap();
    for (id, c) in [
        (0, Ignored),
        (1, Traversable),
        (3, Traversable),
        (4, NotTraversable),
        (6, NotTraversable),
        (7, Ignored),
        (10, Traversable),
        (19, NotTraversable),
        (23, Traversable),
        (31, NotTraversable),
        (33, Traversable),
        (34, NotTraversable),
    ] {
        assert_eq!(r.classify(id), c, "rellis {id}");
    }
    // USL uses the KITTI ids and classes
    let u = LabelMap::for_dataset("semanticusl").unwrap();
    for id in k.ids() {
        assert_eq!(u.classify(id), k.classify(id), "usl {id}");
    }
}

#[test]
fn real_label_files_map_with_the_documented_traversable_share() {
    let k = LabelMap::for_dataset("semantickitti").unwrap();
    let labels = read_labels(&data("semantickitti/sequences/00/labels/000000.label")).unwrap();
    let s = k.stats(&labels);
    assert_eq!(s.total(), 124_668);
    assert_eq!(s.unknown, 0, "every id of the file is in the map");
    println!(
        "KITTI 00/000000: {} traversable / {} not / {} ignored: {:.1} % of all points, {:.1} % of labelled",
        s.traversable,
        s.not_traversable,
        s.ignored,
        100.0 * s.traversable_share(),
        100.0 * s.traversable_share_of_labelled()
    );
    assert!(
        (0.52..0.56).contains(&s.traversable_share()),
        "SOURCES.md: about 54 %"
    );

    let r = LabelMap::for_dataset("rellis3d").unwrap();
    let scan = read_scan(&data(RELLIS_104)).unwrap();
    let labels = scan.labels.clone().unwrap();
    let s = r.stats(&labels);
    assert_eq!(s.unknown, 0);
    let returns: Vec<u32> = scan
        .points
        .iter()
        .zip(&labels)
        .filter(|(p, _)| p.is_finite() && !p.is_no_return())
        .map(|(_, &l)| l)
        .collect();
    let sr = r.stats(&returns);
    println!(
        "RELLIS 00000/000104: {} traversable / {} not / {} ignored of {} slots: {:.1} % of all slots, \
         {:.1} % of the {} returns, {:.1} % of labelled",
        s.traversable,
        s.not_traversable,
        s.ignored,
        s.total(),
        100.0 * s.traversable_share(),
        100.0 * sr.traversable_share(),
        sr.total(),
        100.0 * s.traversable_share_of_labelled()
    );
    assert!(s.traversable > 0 && s.not_traversable > 0);
    let targets = scan.targets(&r).unwrap();
    assert_eq!(
        targets.iter().filter(|t| **t == Some(true)).count(),
        s.traversable
    );
    assert_eq!(targets.iter().filter(|t| t.is_none()).count(), s.ignored);
}

#[test]
fn unknown_ids_are_ignored_and_counted() {
    let k = LabelMap::for_dataset("semantickitti").unwrap();
    let s = k.stats(&[40, 2, 2, 300, 0x0001_0028]);
    assert_eq!((s.traversable, s.ignored, s.unknown), (2, 3, 3));
    assert_eq!(s.unknown_ids, vec![2, 300]);
    assert_eq!(k.classify(2), Class::Ignored);
}

#[test]
fn user_label_map_file_loads_and_bad_ones_fail() {
    let d = temp_dir("labelmap");
    let good = d.join("mine.toml");
    std::fs::write(
        &good,
        "dataset = \"mine\"\n[labels]\n5 = { name = \"floor\", class = \"traversable\" }\n\
         9 = { name = \"wall\", class = \"not_traversable\" }\n",
    )
    .unwrap();
    let m = LabelMap::from_file(&good).unwrap();
    assert_eq!(
        m.to_targets(&[5, 9, 7]),
        vec![Some(true), Some(false), None]
    );
    let bad = d.join("bad.toml");
    std::fs::write(
        &bad,
        "dataset = \"x\"\n[labels]\n5 = { name = \"f\", class = \"maybe\" }\n",
    )
    .unwrap();
    assert!(LabelMap::from_file(&bad).is_err());
    assert!(LabelMap::from_file(&d.join("missing.toml")).is_err());
}

// ---------------------------------------------------------------- PLY

#[test]
fn hand_written_ascii_ply_skips_faces_and_reads_labels() {
    let s = read_ply(&fixture("io/ascii_labels.ply")).unwrap();
    assert_eq!(s.len(), 5);
    assert_eq!(s.points[0], Point::new(1.5, -2.25, 0.125));
    assert_eq!(s.points[1], Point::new(-10.0, 4.0, 0.1));
    assert_eq!(s.points[2], Point::new(0.0, 0.0, 0.0));
    assert!(s.points[3].x.is_nan() && s.points[3].y == 1.0);
    assert_eq!(s.points[4], Point::new(3.0, 2.0, 1.0));
    // 262216 = instance 4, semantic 72; -1 wraps to 0xFFFF like a u32 label would
    assert_eq!(s.labels, Some(vec![40, 72, 0, 0xFFFF, 72]));
    assert_eq!(s.intensity, Some(vec![0.5, 0.25, 0.0, 1.0, 0.75]));
    assert_eq!(s.no_return_count(), 1);
    assert_eq!(s.non_finite_count(), 1);
    // through the dispatcher too
    assert_eq!(
        read_scan(&fixture("io/ascii_labels.ply"))
            .unwrap()
            .points
            .len(),
        5
    );
}

/// The points of the Open3D fixtures (see `gen_open3d.py`).
fn o3d_points() -> Vec<Point> {
    (0..50)
        .map(|i| Point::new(0.5 * i as f32, -0.25 * i as f32, 0.125 * (i % 7) as f32))
        .collect()
}

#[test]
fn open3d_ply_files_read() {
    for f in ["io/o3d_ascii.ply", "io/o3d_binary.ply"] {
        let s = read_scan(&fixture(f)).unwrap();
        assert_eq!(s.points, o3d_points(), "{f}");
        assert_eq!(s.labels, None);
        assert_eq!(s.intensity, None);
    }
}

/// A binary PLY with a scalar element before the vertices and a face list after them.
fn binary_ply(little: bool, labels: &[i16], pts: &[[f64; 3]]) -> Vec<u8> {
    let fmt = if little {
        "binary_little_endian"
    } else {
        "binary_big_endian"
    };
    let mut b = format!(
        "ply\r\nformat {fmt} 1.0\r\nelement camera 2\r\nproperty float view_x\r\nproperty uchar id\r\n\
         element vertex {}\r\nproperty double x\r\nproperty uint8 skip_me\r\nproperty double y\r\n\
         property double z\r\nproperty short class\r\nproperty float reflectance\r\n\
         element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n",
        pts.len()
    )
    .into_bytes();
    macro_rules! put {
        ($v:expr) => {
            if little {
                b.extend_from_slice(&$v.to_le_bytes())
            } else {
                b.extend_from_slice(&$v.to_be_bytes())
            }
        };
    }
    for k in 0..2u8 {
        put!(f32::from(k) * 3.0);
        b.push(k);
    }
    for (p, &l) in pts.iter().zip(labels) {
        put!(p[0]);
        b.push(0xAB);
        put!(p[1]);
        put!(p[2]);
        put!(l);
        put!(0.5f32);
    }
    b.push(3);
    for v in [0i32, 1, 2] {
        put!(v);
    }
    b
}

#[test]
fn binary_ply_both_byte_orders_skip_other_elements_and_properties() {
    let pts = [[1.0, 2.0, 3.0], [-0.5, 1e3, -7.25], [0.0, 0.0, 0.0]];
    for little in [true, false] {
        let s = parse_ply(&binary_ply(little, &[40, 51, -1], &pts)).unwrap();
        assert_eq!(
            s.points,
            vec![
                Point::new(1.0, 2.0, 3.0),
                Point::new(-0.5, 1000.0, -7.25),
                Point::new(0.0, 0.0, 0.0)
            ],
            "little endian: {little}"
        );
        assert_eq!(s.labels, Some(vec![40, 51, 0xFFFF]));
        assert_eq!(s.intensity, Some(vec![0.5; 3]));
    }
}

#[test]
fn ply_writer_roundtrips_through_a_file() {
    let pts = vec![
        Point::new(1.0, 2.0, 3.0),
        Point::new(-1e-3, 45.0, -2.0),
        Point::new(f32::NAN, 0.0, f32::INFINITY),
    ];
    let colors = [[255, 0, 0], [0, 255, 0], [0, 0, 255]];
    let probs = [0.25f32, 0.75, 0.5];
    let labels = [1u8, 0, 2];
    let d = temp_dir("plywrite");
    let path = d.join("out.ply");
    write_ply(
        &path,
        &pts,
        &colors,
        &[
            ("probability", PlyColumn::F32(&probs)),
            ("label", PlyColumn::U8(&labels)),
        ],
    )
    .unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let header = String::from_utf8_lossy(&bytes[..bytes.len().min(400)]).to_string();
    assert!(header.contains("format binary_little_endian 1.0"));
    assert!(header.contains("property uchar red\nproperty uchar green\nproperty uchar blue\n"));
    assert!(header.contains("property float probability\nproperty uchar label\nend_header\n"));
    let s = read_ply(&path).unwrap();
    assert_eq!(s.points[..2], pts[..2]);
    assert!(s.points[2].x.is_nan() && s.points[2].z == f32::INFINITY);
    assert_eq!(s.labels, Some(vec![1, 0, 2]));
    assert_eq!(s.source, path);
    // every byte after the header: 3 floats + 3 colours + float + u8 = 20 per point
    let body = bytes.len() - (header.find("end_header\n").unwrap() + 11);
    assert_eq!(body, 3 * 20);
    // no colours, u32 labels
    let b = ply_bytes(
        &pts,
        &[],
        &[("label", PlyColumn::U32(&[70, 0x0002_0048, 9]))],
    )
    .unwrap();
    assert_eq!(parse_ply(&b).unwrap().labels, Some(vec![70, 72, 9]));
}

// ---------------------------------------------------------------- PCD

#[test]
fn hand_written_ascii_pcd_keeps_nan_slots_in_order() {
    let s = read_pcd(&fixture("io/ascii_labels.pcd")).unwrap();
    assert_eq!(s.len(), 6, "3 x 2 organised cloud");
    assert_eq!(s.points[0], Point::new(1.5, -2.25, 0.125));
    assert!(!s.points[1].is_finite() && !s.points[5].is_finite());
    assert_eq!(s.points[2], Point::new(-10.0, 4.0, 0.1));
    assert!(s.points[3].is_no_return());
    assert_eq!(s.points[4], Point::new(3.0, 2.0, 1.0));
    assert_eq!(s.labels, Some(vec![40, 0, 48, 0, 72, 0]));
    assert_eq!(s.intensity, Some(vec![0.5, 0.0, 0.25, 0.0, 0.75, 0.0]));
    assert_eq!(s.non_finite_count(), 2);
    assert_eq!(s.no_return_count(), 1);
}

#[test]
fn open3d_pcd_files_read_ascii_binary_and_compressed() {
    for f in [
        "io/o3d_ascii.pcd",
        "io/o3d_binary.pcd",
        "io/o3d_compressed.pcd",
    ] {
        let s = read_scan(&fixture(f)).unwrap();
        assert_eq!(s.points, o3d_points(), "{f}");
        assert_eq!(s.labels, None);
    }
}

#[test]
fn pcd_writer_roundtrips_ascii_and_binary_with_labels() {
    let pts = vec![
        Point::new(0.1, -0.2, 0.3),
        Point::new(f32::NAN, f32::NAN, f32::NAN),
        Point::new(1e6, -1e-6, 0.0),
    ];
    let labels = [10u32, 0, 72];
    let d = temp_dir("pcdwrite");
    for binary in [false, true] {
        let path = d.join(if binary { "b.pcd" } else { "a.pcd" });
        write_pcd(&path, &pts, Some(&labels), binary).unwrap();
        let s = read_scan(&path).unwrap();
        assert_eq!(s.points[0], pts[0], "binary {binary}");
        assert!(s.points[1].x.is_nan());
        assert_eq!(s.points[2], pts[2]);
        assert_eq!(s.labels, Some(labels.to_vec()));
    }
    assert!(pcd_bytes(&pts, Some(&[1]), true).is_err());
}

// ---------------------------------------------------------------- malformed input

#[test]
fn malformed_files_give_errors_not_panics() {
    for f in [
        "io/truncated.bin",
        "io/missing_z.ply",
        "io/short_ascii.ply",
        "io/vertex_list.ply",
        "io/no_end_header.ply",
        "io/truncated_binary.pcd",
        "io/size_mismatch.pcd",
    ] {
        let e = read_scan(&fixture(f));
        assert!(e.is_err(), "{f} should not read");
        let msg = format!("{:#}", e.unwrap_err());
        assert!(
            msg.contains(f.trim_start_matches("io/")),
            "error names the file: {msg}"
        );
    }
    let msg = format!(
        "{:#}",
        read_scan(&fixture("io/vertex_list.ply")).unwrap_err()
    );
    assert!(msg.contains("list"), "{msg}");
    let msg = format!("{:#}", read_scan(&fixture("io/truncated.bin")).unwrap_err());
    assert!(msg.contains("multiple of 16"), "{msg}");
    assert!(
        read_scan(Path::new("scan.xyz")).is_err(),
        "unknown extension"
    );
    assert!(read_scan(&fixture("io/does-not-exist.bin")).is_err());
    assert!(parse_ply(b"not a ply\n").is_err());
    assert!(parse_ply(b"ply\nformat binary_middle_endian 1.0\nend_header\n").is_err());
    assert!(parse_ply(b"ply\nformat ascii 1.0\nproperty float x\nend_header\n").is_err());
    assert!(parse_ply(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 zz\n").is_err());
    assert!(
        parse_pcd(b"VERSION 0.7\nFIELDS x y z\n").is_err(),
        "no DATA line"
    );
    assert!(parse_pcd(b"FIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 1\nDATA ascii\n1 2\n").is_err());
    assert!(
        parse_pcd(
            b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n"
        )
        .is_err()
    );
    assert!(
        parse_pcd(b"FIELDS x y z\nSIZE 2 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n").is_err(),
        "F 2"
    );
}

#[test]
fn huge_announced_counts_fail_without_allocating() {
    let b = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n\0\0\0\0";
    assert!(parse_ply(b).is_err());
    let b = b"ply\nformat ascii 1.0\nelement vertex 4000000000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n";
    assert!(parse_ply(b).is_err());
    let b = b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 4000000000000000\nDATA binary_compressed\n\x10\0\0\0\0\0\0\x10";
    assert!(parse_pcd(b).is_err());
}

#[test]
fn every_truncation_of_binary_files_is_an_error() {
    for (name, parse) in [
        (
            "io/o3d_binary.ply",
            parse_ply as fn(&[u8]) -> anyhow::Result<Scan>,
        ),
        ("io/o3d_binary.pcd", parse_pcd),
        ("io/o3d_compressed.pcd", parse_pcd),
    ] {
        let bytes = std::fs::read(fixture(name)).unwrap();
        assert!(parse(&bytes).is_ok(), "{name}");
        for cut in 0..bytes.len() {
            assert!(
                parse(&bytes[..cut]).is_err(),
                "{name} cut at {cut} of {}",
                bytes.len()
            );
        }
    }
    let b = binary_ply(true, &[1, 2], &[[0.0; 3], [1.0; 3]]);
    // cutting inside the trailing face list is an error only once we need it: the vertices
    // come first, so the reader stops after them; cutting inside vertices is an error
    let vertex_end = b.len() - 13;
    assert!(parse_ply(&b[..vertex_end]).is_ok());
    assert!(parse_ply(&b[..vertex_end - 1]).is_err());
}

#[test]
fn label_count_must_match_the_scan() {
    let d = temp_dir("labelcount");
    let vel = d.join("sequences/07/velodyne");
    let lab = d.join("sequences/07/labels");
    std::fs::create_dir_all(&vel).unwrap();
    std::fs::create_dir_all(&lab).unwrap();
    let pts = [
        Point::new(1.0, 2.0, 3.0),
        Point::new(4.0, 5.0, 6.0),
        Point::new(0.0, 0.0, 0.0),
    ];
    std::fs::write(vel.join("000000.bin"), bin_bytes(&pts, None)).unwrap();
    let labels = |ids: &[u32]| {
        ids.iter()
            .flat_map(|v| v.to_le_bytes())
            .collect::<Vec<u8>>()
    };
    std::fs::write(lab.join("000000.label"), labels(&[40, 50])).unwrap();
    let msg = format!("{:#}", read_scan(&vel.join("000000.bin")).unwrap_err());
    assert!(
        msg.contains("2 labels") && msg.contains("3 points"),
        "{msg}"
    );
    // length not a multiple of 4
    std::fs::write(lab.join("000000.label"), [0u8; 7]).unwrap();
    assert!(read_scan(&vel.join("000000.bin")).is_err());
    // right count: read, with instance bits dropped
    std::fs::write(lab.join("000000.label"), labels(&[40, 0x0003_0032, 0])).unwrap();
    assert_eq!(
        read_scan(&vel.join("000000.bin")).unwrap().labels,
        Some(vec![40, 50, 0])
    );
    // an explicit label file of the wrong size
    let other = d.join("other.label");
    std::fs::write(&other, labels(&[1])).unwrap();
    assert!(read_scan_with_labels(&vel.join("000000.bin"), &other).is_err());
}

// ---------------------------------------------------------------- dataset walker

#[test]
fn walker_finds_the_bundled_scans_in_all_layouts() {
    let all = walk(&data(""), &SequenceFilter::all()).unwrap();
    let find = |rel: &str| {
        all.iter()
            .find(|e| e.scan == data(rel))
            .unwrap_or_else(|| panic!("{rel} not found in {all:#?}"))
    };
    for f in ["000000", "000001", "000002"] {
        let e = find(&format!("semantickitti/sequences/00/velodyne/{f}.bin"));
        assert_eq!(e.layout, Layout::SemanticKitti);
        assert_eq!((e.sequence.as_str(), e.frame.as_str()), ("00", f));
        assert_eq!(
            e.labels,
            Some(data(&format!(
                "semantickitti/sequences/00/labels/{f}.label"
            )))
        );
    }
    let r = find(RELLIS_104);
    assert_eq!(
        (r.layout, r.sequence.as_str(), r.frame.as_str()),
        (Layout::Rellis, "00000", "000104")
    );
    assert_eq!(
        r.labels,
        Some(data(
            "rellis3d/00000/os1_cloud_node_semantickitti_label_id/000104.label"
        ))
    );
    let o = find(OUSTER_64);
    assert_eq!(
        (o.layout, o.sequence.as_str(), o.labels.as_ref()),
        (Layout::Plain, "ouster", None)
    );
    // sorted, deterministic, no duplicates, and no label or config files taken for scans
    let mut sorted = all.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted, all);
    assert_eq!(walk(&data(""), &SequenceFilter::all()).unwrap(), all);
    assert!(all.iter().all(|e| {
        e.scan
            .extension()
            .is_some_and(|x| x == "bin" || x == "ply" || x == "pcd")
    }));
    // every entry reads, with its labels where the walker found them
    for e in &all {
        let s = read_scan(&e.scan).unwrap();
        assert_eq!(s.labels.is_some(), e.labels.is_some(), "{:?}", e.scan);
    }
}

#[test]
fn walker_filters_sequences() {
    let kitti = walk(&data("semantickitti"), &SequenceFilter::parse("00")).unwrap();
    assert_eq!(kitti.len(), 3);
    assert!(
        walk(&data("semantickitti"), &SequenceFilter::parse("01,02"))
            .unwrap()
            .is_empty()
    );
    // numeric match: "0" keeps KITTI "00" and RELLIS "00000"
    let zero = walk(&data(""), &SequenceFilter::only(&["0"])).unwrap();
    assert_eq!(zero.len(), 4);
    assert!(zero.iter().all(|e| e.layout != Layout::Plain));
    let ouster = walk(&data(""), &SequenceFilter::parse("ouster")).unwrap();
    assert_eq!(
        ouster.iter().map(|e| e.frame.as_str()).collect::<Vec<_>>(),
        vec!["os1-64_frame0"]
    );
    // rooted at a sequence or at the scan folder itself
    assert_eq!(
        walk(
            &data("semantickitti/sequences/00/velodyne"),
            &SequenceFilter::all()
        )
        .unwrap(),
        kitti
    );
    assert!(walk(&data("missing-folder"), &SequenceFilter::all()).is_err());
}

#[test]
fn walker_pairs_side_by_side_labels_in_a_plain_folder() {
    let d = temp_dir("plain");
    let pts = [Point::new(1.0, 0.0, 0.0)];
    for name in ["b", "a", "c"] {
        std::fs::write(d.join(format!("{name}.bin")), bin_bytes(&pts, None)).unwrap();
    }
    std::fs::write(d.join("a.label"), 40u32.to_le_bytes()).unwrap();
    std::fs::write(d.join("c.label"), 50u32.to_le_bytes()).unwrap();
    std::fs::write(d.join("notes.txt"), "not a scan").unwrap();
    let e = walk(&d, &SequenceFilter::all()).unwrap();
    assert_eq!(
        e.iter().map(|e| e.frame.as_str()).collect::<Vec<_>>(),
        vec!["a", "b", "c"]
    );
    assert_eq!(e[0].labels, Some(d.join("a.label")));
    assert_eq!(e[1].labels, None);
    assert_eq!(e[2].labels, Some(d.join("c.label")));
    assert!(e.iter().all(|e| e.layout == Layout::Plain));
    assert_eq!(read_scan(&e[2].scan).unwrap().labels, Some(vec![50]));
}

// ---------------------------------------------------------------- properties

mod prop {
    use super::*;
    use proptest::prelude::*;

    fn finite() -> impl Strategy<Value = f32> {
        -1e4f32..1e4
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn ply_and_pcd_writers_roundtrip(
            rows in proptest::collection::vec((finite(), finite(), finite(), 0u32..300), 0..40)
        ) {
            let pts: Vec<Point> = rows.iter().map(|r| Point::new(r.0, r.1, r.2)).collect();
            let labels: Vec<u32> = rows.iter().map(|r| r.3).collect();
            let ply = parse_ply(&ply_bytes(&pts, &[], &[("label", PlyColumn::U32(&labels))]).unwrap()).unwrap();
            prop_assert_eq!(&ply.points, &pts);
            prop_assert_eq!(ply.labels.as_ref(), Some(&labels));
            for binary in [false, true] {
                let pcd = parse_pcd(&pcd_bytes(&pts, Some(&labels), binary).unwrap()).unwrap();
                prop_assert_eq!(&pcd.points, &pts);
                prop_assert_eq!(pcd.labels.as_ref(), Some(&labels));
            }
        }

        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut ply = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nproperty int label\nend_header\n".to_vec();
            ply.extend_from_slice(&bytes);
            let _ = parse_ply(&ply);
            let _ = parse_ply(&bytes);
            let mut pcd = b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 3\nDATA binary_compressed\n".to_vec();
            pcd.extend_from_slice(&bytes);
            let _ = parse_pcd(&pcd);
            let _ = parse_pcd(&bytes);
        }
    }
}
