//! ROS 2 bags in MCAP (rosbag2's default storage): the topics a bag holds, its messages in
//! bag order (streamed: memory follows the largest chunk, not the file), and a writer for
//! bags of CDR messages with `ros2msg` schemas (what rosbag2, Foxglove and RViz read).
//! Message payloads are decoded by [`super::ros2`].
//!
//! Bags cut off mid-recording (a robot lost power: no summary, no footer, a partial chunk)
//! are read up to the cut: [`read`] yields every complete message before it and then
//! [`Messages::cut`] says where and why the bag ends early; [`topics`] counts the messages
//! of such a bag by reading it.

use anyhow::{Context, Result};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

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
    // A bag cut off mid-recording has no footer: its summary cannot be read, its messages
    // up to the cut can.
    let s = summary(&mut file).ok().flatten();
    if let Some((s, stats)) = s.as_ref().and_then(|s| s.stats.as_ref().map(|st| (s, st))) {
        for (id, ch) in &s.channels {
            let n = stats.channel_message_counts.get(id).copied().unwrap_or(0);
            add(&mut out, ch, n);
        }
    } else {
        let mut msgs = read(path)?;
        for m in msgs.by_ref() {
            add(&mut out, &m.channel, 1);
        }
        if let Some(cut) = msgs.cut()
            && cut.messages == 0
        {
            anyhow::bail!("reading {}: {cut}", path.display());
        }
    }
    Ok(out.into_values().collect())
}

/// Where and why a bag ends before its footer.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Cut {
    /// Complete messages read before the cut (every topic).
    pub messages: u64,
    /// Bytes of the file read when the cut was found.
    pub offset: u64,
    /// Bytes in the file.
    pub file_len: u64,
    /// What the reader found there.
    pub error: String,
}

impl std::fmt::Display for Cut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "the bag is cut off after {} complete messages (byte {} of {}: {}); a recording \
             that lost power mid-write, the rest of the file cannot be read",
            self.messages, self.offset, self.file_len, self.error
        )
    }
}

/// A `Read` that counts the bytes it has passed on.
struct Counted<R> {
    inner: R,
    n: Arc<AtomicU64>,
}

impl<R: Read> Read for Counted<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let k = self.inner.read(buf)?;
        self.n.fetch_add(k as u64, Ordering::Relaxed);
        Ok(k)
    }
}

/// The messages of a bag in bag order, up to its end or its cut ([`Messages::cut`]).
pub struct Messages {
    reader: mcap::io::MessageReader<Counted<BufReader<File>>>,
    read: Arc<AtomicU64>,
    file_len: u64,
    count: u64,
    cut: Option<Cut>,
}

impl Messages {
    /// Why the bag ended early, once iteration has stopped (`None`: it ended with its footer).
    pub fn cut(&self) -> Option<&Cut> {
        self.cut.as_ref()
    }
}

impl Iterator for Messages {
    type Item = mcap::Message<'static>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.cut.is_some() {
            return None;
        }
        match self.reader.next()? {
            Ok(m) => {
                self.count += 1;
                Some(m)
            }
            Err(e) => {
                self.cut = Some(Cut {
                    messages: self.count,
                    offset: self.read.load(Ordering::Relaxed),
                    file_len: self.file_len,
                    error: e.to_string(),
                });
                None
            }
        }
    }
}

/// Every complete message of the bag at `path`, in bag order, stopping at a cut or a
/// malformed record ([`Messages::cut`] says which, and where).
///
/// # Errors
/// An unreadable file.
pub fn read(path: &Path) -> Result<Messages> {
    let file = File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let file_len = file.metadata()?.len();
    let n = Arc::new(AtomicU64::new(0));
    let src = Counted {
        inner: BufReader::new(file),
        n: Arc::clone(&n),
    };
    Ok(Messages {
        reader: mcap::io::MessageReader::new(src),
        read: n,
        file_len,
        count: 0,
        cut: None,
    })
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

    #[test]
    fn a_cut_bag_yields_every_complete_message_and_says_where_it_ends() {
        let dir = std::env::temp_dir().join(format!("trav-cut-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("full.mcap");
        let mut w = BagWriter::create(&path).unwrap();
        let a = w.channel("/a", "sensor_msgs/msg/PointCloud2", "x").unwrap();
        // Each message bigger than a chunk: one chunk per message, as clouds are recorded.
        let mut x = 1u32;
        let payload = |i: u8, x: &mut u32| -> Vec<u8> {
            let mut v = vec![i];
            v.extend((0..900_000).map(|_| {
                *x ^= *x << 13;
                *x ^= *x >> 17;
                *x ^= *x << 5;
                *x as u8
            }));
            v
        };
        for i in 0..3u8 {
            w.write(a, u64::from(i), u64::from(i), &payload(i, &mut x))
                .unwrap();
        }
        w.finish().unwrap();
        let bytes = std::fs::read(&path).unwrap();

        let mut all = read(&path).unwrap();
        assert_eq!(
            all.by_ref().map(|m| m.data[0]).collect::<Vec<_>>(),
            [0, 1, 2]
        );
        assert_eq!(all.cut(), None);

        // Cut in the middle of the last message's chunk, and before the footer.
        for keep in [bytes.len() * 5 / 6, bytes.len() - 30] {
            let cut = dir.join(format!("cut{keep}.mcap"));
            std::fs::write(&cut, &bytes[..keep]).unwrap();
            let mut m = read(&cut).unwrap();
            let got: Vec<u8> = m.by_ref().map(|m| m.data[0]).collect();
            let c = m.cut().cloned().expect("a cut bag reports its cut");
            assert!(!got.is_empty() && got.iter().enumerate().all(|(i, &d)| d == i as u8));
            assert_eq!(c.messages, got.len() as u64);
            assert_eq!(c.file_len, keep as u64);
            assert!(c.to_string().contains("cut off after"), "{c}");
            // Its topics are counted by reading it (no footer, no summary).
            let t = topics(&cut).unwrap();
            assert_eq!(
                (t[0].name.as_str(), t[0].messages),
                ("/a", got.len() as u64)
            );
        }
        // Nothing complete at all: an error, not an empty bag.
        let head = dir.join("head.mcap");
        std::fs::write(&head, &bytes[..100]).unwrap();
        let mut m = read(&head).unwrap();
        assert_eq!(m.by_ref().count(), 0);
        assert!(m.cut().is_some());
        assert!(topics(&head).is_err());
    }
}
