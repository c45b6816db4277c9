//! `trav infer BAG.mcap --topic TOPIC --out DIR`: every `sensor_msgs/msg/PointCloud2` of a
//! topic of a ROS 2 bag (MCAP storage) through the network of `trav infer`.
//!
//! Writes into DIR:
//! - `NNNNNN.npy` per message (index in bag order on the topic, from 0): per-point
//!   probability, NaN for dropped points, exactly what `trav infer` writes for the same
//!   points as one scan (points in row-major order, NaN records kept);
//! - `labels.mcap`: per message, the cloud again (same stamp, frame and layout) with two
//!   fields appended, `traversability` (float32 probability) and `label` (uint8 1 / 0 / 255),
//!   on `TOPIC/traversability`, and the planner's `nav_msgs/msg/OccupancyGrid` on
//!   `TOPIC/occupancy_grid`, both logged at the input message's time;
//! - `latency.csv`: per message, decode / network / write milliseconds.
//!
//! This module wires `crate::io::bag`, `crate::io::ros2` and `crate::pipeline` together; its
//! parent `trav infer` dispatches to it.

use super::Args;
use crate::io::bag::{self, BagWriter, Topic};
use crate::io::npy;
use crate::io::ros2;
use crate::pipeline::cloud;
use crate::pipeline::{LABEL_DROPPED, LABEL_TRAVERSABLE, Network, Resolved};
use anyhow::{Context, Result, anyhow, bail};
use std::fmt::Write as _;
use std::path::Path;
use std::time::Instant;

/// Whether `path` names a ROS 2 bag file (`.mcap`).
pub fn is_bag(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// `TOPIC (N messages), ...` of the bag's PointCloud2 topics, or a note that it has none.
fn cloud_topics(topics: &[Topic]) -> String {
    let l: Vec<String> = topics
        .iter()
        .filter(|t| t.schema == ros2::POINTCLOUD2)
        .map(|t| format!("{} ({} messages)", t.name, t.messages))
        .collect();
    if l.is_empty() {
        "none".to_owned()
    } else {
        l.join(", ")
    }
}

/// Checks that `topic` is a CDR PointCloud2 topic of the bag; the error lists those it has.
fn check_topic<'a>(bag: &Path, topics: &'a [Topic], topic: Option<&str>) -> Result<&'a Topic> {
    let Some(topic) = topic else {
        bail!(
            "{} is a ROS 2 bag: give --topic (its sensor_msgs/msg/PointCloud2 topics: {})",
            bag.display(),
            cloud_topics(topics)
        );
    };
    let Some(t) = topics.iter().find(|t| t.name == topic) else {
        bail!(
            "topic `{topic}` is not in {} (its sensor_msgs/msg/PointCloud2 topics: {})",
            bag.display(),
            cloud_topics(topics)
        );
    };
    if t.schema != ros2::POINTCLOUD2 || t.encoding != "cdr" {
        bail!(
            "topic `{topic}` of {} carries `{}` messages in `{}`, not {} in cdr (its PointCloud2 topics: {})",
            bag.display(),
            t.schema,
            t.encoding,
            ros2::POINTCLOUD2,
            cloud_topics(topics)
        );
    }
    Ok(t)
}

/// Runs `trav infer` on a bag.
///
/// # Errors
/// A missing or wrong topic, a malformed bag or message, engine errors, unwritable outputs.
pub(crate) fn run(args: &Args, res: &Resolved) -> Result<()> {
    if args.grid.is_some() {
        bail!(
            "--grid writes the map of one scan; a bag's occupancy grids are in DIR/labels.mcap \
             (set them up with --grid-resolution, --grid-cells, --grid-max-z)"
        );
    }
    let topics = bag::topics(&args.scan)?;
    let t = check_topic(&args.scan, &topics, args.topic.as_deref())?;
    let topic = t.name.as_str();
    let dir = &args.out;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let net = Network::for_run(&args.engine, res, args.arch.as_deref())?
        .with_kernels(crate::pipeline::kernels(&args.isa)?);
    let exec = args.threads.map_or_else(
        crate::threads::Threads::all_cores,
        crate::threads::Threads::new,
    );
    let pre = args.pre.config();
    let gc = trav_core::grid::GridConfig {
        max_z: args.grid_max_z,
        ..trav_core::grid::GridConfig::centred(args.grid_resolution, args.grid_cells)
    };
    let mut grid = vec![0i8; gc.cells()];

    let labels_path = dir.join("labels.mcap");
    let mut out = BagWriter::create(&labels_path)?;
    let cloud_ch = out.channel(
        &format!("{topic}/traversability"),
        ros2::POINTCLOUD2,
        &ros2::pointcloud2_schema(),
    )?;
    let grid_ch = out.channel(
        &format!("{topic}/occupancy_grid"),
        ros2::OCCUPANCY_GRID,
        &ros2::occupancy_grid_schema(),
    )?;
    let mut csv = String::from(
        "index,log_time_ns,stamp_sec,stamp_nanosec,points,kept,traversable,voxels,decode_ms,infer_ms,write_ms,total_ms\n",
    );
    let bar = indicatif::ProgressBar::new(t.messages);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{spinner} [{elapsed_precise}] {bar:40} {pos}/{len} clouds ({per_sec}, {eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let (mut n, mut points_total, mut kept_total, mut trav_total) =
        (0usize, 0usize, 0usize, 0usize);
    let mut frame_ms: Vec<f64> = Vec::new();
    let mut msgs = bag::read(&args.scan)?;
    for m in msgs.by_ref() {
        if m.channel.topic != topic {
            continue;
        }
        let what = || format!("message {n} of {topic} (log time {} ns)", m.log_time);
        let t0 = Instant::now();
        let (mut cloud, points) = cloud::decode(&m.data, usize::MAX).with_context(what)?;
        let t1 = Instant::now();
        let p = net
            .predict(&points, &pre, res.voxel, &exec)
            .with_context(what)?;
        let t2 = Instant::now();
        let npy_path = dir.join(format!("{n:06}.npy"));
        npy::write_f32(&npy_path, &[p.probs.len()], &p.probs)
            .with_context(|| format!("writing {}", npy_path.display()))?;
        let labeled = cloud::labeled_cdr(&mut cloud, &p)?;
        out.write(cloud_ch, m.log_time, m.publish_time, &labeled)?;
        trav_core::grid::occupancy(&points[..], &p.probs_u8, &p.labels, &gc, &mut grid)
            .map_err(|e| anyhow!("occupancy grid of {}: {e}", what()))?;
        let g = ros2::occupancy_grid_cdr(&cloud.header, &grid, &gc);
        out.write(grid_ch, m.log_time, m.publish_time, &g)?;
        let t3 = Instant::now();
        let kept = p.labels.iter().filter(|&&l| l != LABEL_DROPPED).count();
        let trav = p.labels.iter().filter(|&&l| l == LABEL_TRAVERSABLE).count();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        writeln!(
            csv,
            "{n},{},{},{},{},{kept},{trav},{},{:.3},{:.3},{:.3},{:.3}",
            m.log_time,
            cloud.header.sec,
            cloud.header.nanosec,
            points.len(),
            p.voxels,
            ms(t0, t1),
            ms(t1, t2),
            ms(t2, t3),
            ms(t0, t3)
        )?;
        frame_ms.push(ms(t0, t3));
        n += 1;
        points_total += points.len();
        kept_total += kept;
        trav_total += trav;
        bar.inc(1);
    }
    bar.finish_and_clear();
    out.finish()?;
    let cut = msgs.cut().map(|c| {
        eprintln!(
            "trav: warning: {}: {c}; the {n} complete clouds of {topic} before it were processed",
            args.scan.display()
        );
        format!(" (the bag is cut off after {n} clouds, see above)")
    });
    let csv_path = dir.join("latency.csv");
    std::fs::write(&csv_path, csv).with_context(|| format!("writing {}", csv_path.display()))?;
    frame_ms.sort_by(f64::total_cmp);
    let median = frame_ms.get(frame_ms.len() / 2).copied().unwrap_or(0.0);
    let max = frame_ms.last().copied().unwrap_or(0.0);
    println!(
        "{} {topic}: {n} clouds, {points_total} points ({kept_total} kept), {:.1} % traversable (threshold {}, {} engine), {median:.0} ms median / {max:.0} ms max per cloud; wrote {}/000000.npy..{:06}.npy, {} and {}{}",
        args.scan.display(),
        if kept_total > 0 {
            100.0 * trav_total as f64 / kept_total as f64
        } else {
            0.0
        },
        net.threshold(),
        net.engine(),
        dir.display(),
        n.saturating_sub(1),
        labels_path.display(),
        csv_path.display(),
        cut.unwrap_or_default()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn topic(name: &str, schema: &str) -> Topic {
        Topic {
            name: name.into(),
            schema: schema.into(),
            encoding: "cdr".into(),
            messages: 3,
        }
    }

    #[test]
    fn missing_topic_lists_the_cloud_topics() {
        let t = [
            topic("/os/points", ros2::POINTCLOUD2),
            topic("/imu", "sensor_msgs/msg/Imu"),
            topic("/velodyne_points", ros2::POINTCLOUD2),
        ];
        let bag = Path::new("drive.mcap");
        let e = check_topic(bag, &t, Some("/points"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("topic `/points` is not in drive.mcap"), "{e}");
        assert!(
            e.contains("/os/points (3 messages), /velodyne_points (3 messages)"),
            "{e}"
        );
        assert!(!e.contains("/imu"), "{e}");
        let e = check_topic(bag, &t, Some("/imu")).unwrap_err().to_string();
        assert!(e.contains("sensor_msgs/msg/Imu"), "{e}");
        let e = check_topic(bag, &t, None).unwrap_err().to_string();
        assert!(e.contains("give --topic"), "{e}");
        assert_eq!(
            check_topic(bag, &t, Some("/os/points")).unwrap().name,
            "/os/points"
        );
        let e = check_topic(bag, &t[1..2], Some("/x"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("topics: none"), "{e}");
    }
}
