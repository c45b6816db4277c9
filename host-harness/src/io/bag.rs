//! ROS 2 bags in MCAP (rosbag2's default storage): the topics a bag holds, its messages in
//! bag order (streamed: memory follows the largest chunk, not the file), and a writer for
//! bags of CDR messages with `ros2msg` schemas (what rosbag2, Foxglove and RViz read).
//! Message payloads are decoded by [`super::ros2`].

use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek};
use std::path::Path;

/// A topic of a bag.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Topic {
    /// Topic name.
    pub name: String,
    /// Schema (message type) name, `sensor_msgs/msg/PointCloud2` for a cloud.
    pub schema: String,
    /// Message encoding (`cdr` for rosbag2).
    pub encoding: String,
    /// Messages on the topic.
    pub messages: u64,
}

/// The summary section of a bag, when it has one (read with two seeks, not the whole file).
fn summary(file: &mut File) -> Result<Option<mcap::Summary>> {
    use mcap::sans_io::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    let len = file.metadata()?.len();
    let mut r =
        SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(len));
    while let Some(ev) = r.next_event() {
        match ev? {
            SummaryReadEvent::ReadRequest(n) => {
                let got = file.read(r.insert(n))?;
                r.notify_read(got);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to)?;
                r.notify_seeked(pos);
            }
        }
    }
    Ok(r.finish())
}

/// The topics of the bag at `path`, sorted by name, with their message counts: from the
/// summary section, or by reading every message when the bag has none (or no statistics).
///
/// # Errors
/// An unreadable or malformed bag.
pub fn topics(path: &Path) -> Result<Vec<Topic>> {
    let mut file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut out: BTreeMap<String, Topic> = BTreeMap::new();
    let add = |out: &mut BTreeMap<String, Topic>, ch: &mcap::Channel<'_>, n: u64| {
        let t = out.entry(ch.topic.clone()).or_insert_with(|| Topic {
            name: ch.topic.clone(),
            schema: ch
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            encoding: ch.message_encoding.clone(),
            messages: 0,
        });
        t.messages += n;
    };
    let s = summary(&mut file).with_context(|| format!("reading {}", path.display()))?;
    if let Some((s, stats)) = s.as_ref().and_then(|s| s.stats.as_ref().map(|st| (s, st))) {
        for (id, ch) in &s.channels {
            let n = stats.channel_message_counts.get(id).copied().unwrap_or(0);
            add(&mut out, ch, n);
        }
    } else {
        for m in messages(path)? {
            let m = m.with_context(|| format!("reading {}", path.display()))?;
            add(&mut out, &m.channel, 1);
        }
    }
    Ok(out.into_values().collect())
}

/// Every message of the bag at `path`, in bag (file) order.
///
/// # Errors
/// An unreadable file (each item: a malformed record).
pub fn messages(
    path: &Path,
) -> Result<impl Iterator<Item = mcap::McapResult<mcap::Message<'static>>>> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    Ok(mcap::io::MessageReader::new(BufReader::new(file)))
}

/// Writes a bag of CDR messages, zstd-compressed chunks, profile `ros2`.
pub struct BagWriter {
    w: mcap::Writer<BufWriter<File>>,
    sequence: HashMap<u16, u32>,
}

impl BagWriter {
    /// Creates (or truncates) the bag at `path`.
    ///
    /// # Errors
    /// I/O errors.
    pub fn create(path: &Path) -> Result<Self> {
        let f = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let w = mcap::WriteOptions::new()
            .profile("ros2")
            .library("trav")
            .create(BufWriter::new(f))?;
        Ok(Self {
            w,
            sequence: HashMap::new(),
        })
    }

    /// A channel for `topic`, its messages of type `schema_name` with the `ros2msg` schema
    /// text `schema`.
    ///
    /// # Errors
    /// The writer's errors.
    pub fn channel(&mut self, topic: &str, schema_name: &str, schema: &str) -> Result<u16> {
        let sid = self
            .w
            .add_schema(schema_name, "ros2msg", schema.as_bytes())?;
        Ok(self.w.add_channel(sid, topic, "cdr", &BTreeMap::new())?)
    }

    /// Writes one message (`log_time`, `publish_time` in nanoseconds).
    ///
    /// # Errors
    /// The writer's errors.
    pub fn write(
        &mut self,
        channel: u16,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<()> {
        let seq = self.sequence.entry(channel).or_insert(0);
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: *seq,
            log_time,
            publish_time,
        };
        *seq += 1;
        Ok(self.w.write_to_known_channel(&header, data)?)
    }

    /// Writes the summary and closes the file.
    ///
    /// # Errors
    /// I/O errors.
    pub fn finish(mut self) -> Result<()> {
        self.w.finish()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_and_messages_round_trip() {
        let dir = std::env::temp_dir().join(format!("trav-bag-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.mcap");
        let mut w = BagWriter::create(&path).unwrap();
        let a = w.channel("/a", "sensor_msgs/msg/PointCloud2", "x").unwrap();
        let b = w
            .channel("/b", "std_msgs/msg/String", "string data")
            .unwrap();
        w.write(a, 10, 10, &[1]).unwrap();
        w.write(b, 11, 11, &[2]).unwrap();
        w.write(a, 12, 12, &[3]).unwrap();
        w.finish().unwrap();
        let t = topics(&path).unwrap();
        assert_eq!(t.len(), 2);
        assert_eq!((t[0].name.as_str(), t[0].messages), ("/a", 2));
        assert_eq!(t[0].schema, "sensor_msgs/msg/PointCloud2");
        assert_eq!((t[1].name.as_str(), t[1].encoding.as_str()), ("/b", "cdr"));
        let m: Vec<_> = messages(&path).unwrap().map(|m| m.unwrap()).collect();
        let seen: Vec<(&str, u64, u8)> = m
            .iter()
            .map(|m| (m.channel.topic.as_str(), m.log_time, m.data[0]))
            .collect();
        assert_eq!(seen, vec![("/a", 10, 1), ("/b", 11, 2), ("/a", 12, 3)]);
    }
}
