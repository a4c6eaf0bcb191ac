//! Reading field logs: summaries like `mcap info`, the native samples for replay, and
//! recovery of files cut short by a crash or a full disk.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use mcap::read::Options;

/// Why a log cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// The file cannot be read.
    #[error("{file}: {source}")]
    Io {
        /// The file.
        file: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file is not MCAP or is damaged beyond the readable part.
    #[error("{file}: not a readable MCAP file: {reason}")]
    Format {
        /// The file.
        file: PathBuf,
        /// What the MCAP reader said.
        reason: String,
    },
}

/// A log file loaded into memory, with its camera file (`X.camera.mcap`, the same
/// time span) when it has one: reading it gives the messages of both, merged in log
/// time order.
pub struct LogFile {
    path: PathBuf,
    /// The readable bytes ([`crate::check`]: up to the first damaged record).
    data: Vec<u8>,
    /// The camera twin: path and readable contents.
    camera: Option<(PathBuf, Vec<u8>)>,
    /// Bytes of the file(s) on disk.
    size: u64,
    /// The first damaged record found by [`crate::check`] (file, byte, what).
    damage: Option<(PathBuf, usize, String)>,
    /// Some bytes at the end are not read: a damaged record, or one cut short.
    cut: bool,
}

impl std::fmt::Debug for LogFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LogFile")
            .field("path", &self.path)
            .field("camera", &self.camera.as_ref().map(|c| &c.0))
            .finish()
    }
}

/// Per-topic numbers of a log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicInfo {
    /// Schema name.
    pub schema: String,
    /// Messages.
    pub count: u64,
    /// First log time, ns.
    pub first_ns: u64,
    /// Last log time, ns.
    pub last_ns: u64,
    /// Payload bytes.
    pub bytes: u64,
}

/// What `viwo log info` prints.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LogInfo {
    /// Topics by name.
    pub topics: BTreeMap<String, TopicInfo>,
    /// Whether the file ends properly (summary and footer); false for a file cut short.
    pub complete: bool,
    /// File size, bytes.
    pub size: u64,
}

impl LogInfo {
    /// Messages in all topics.
    pub fn messages(&self) -> u64 {
        self.topics.values().map(|t| t.count).sum()
    }

    /// First and last log time over all topics, ns.
    pub fn span_ns(&self) -> Option<(u64, u64)> {
        let first = self.topics.values().map(|t| t.first_ns).min()?;
        let last = self.topics.values().map(|t| t.last_ns).max()?;
        Some((first, last))
    }
}

/// One message of a log.
#[derive(Debug, Clone)]
pub struct LoggedMessage<'a> {
    /// MCAP topic.
    pub topic: &'a str,
    /// Schema name.
    pub schema: &'a str,
    /// Log time, ns.
    pub log_time_ns: u64,
    /// Publish time (the sample's own stamp), ns.
    pub publish_time_ns: u64,
    /// CDR payload.
    pub data: &'a [u8],
}

fn read_all(path: &Path) -> Result<Vec<u8>, ReadError> {
    std::fs::read(path).map_err(|source| ReadError::Io {
        file: path.to_path_buf(),
        source,
    })
}

/// A file read and checked: its readable bytes, its size, its first damage.
struct Checked {
    data: Vec<u8>,
    size: u64,
    damage: Option<(usize, String)>,
}

/// Reads `path` and keeps the part before its first damaged record (see
/// [`crate::check`]).
fn read_checked(path: &Path) -> Result<Checked, ReadError> {
    let mut data = read_all(path)?;
    let size = data.len() as u64;
    let c = crate::check::check(&data);
    data.truncate(c.readable);
    Ok(Checked {
        data,
        size,
        damage: c.damage,
    })
}

impl LogFile {
    /// Reads `path` and, when it is a core file with a camera twin next to it, the twin.
    pub fn open(path: &Path) -> Result<Self, ReadError> {
        let mut log = LogFile::open_alone(path)?;
        if let Some(twin) = crate::log::camera_twin(path).filter(|p| p.exists()) {
            let Checked { data, size, damage } = read_checked(&twin)?;
            log.size += size;
            log.cut |= (data.len() as u64) < size;
            if log.damage.is_none() {
                log.damage = damage.map(|(at, why)| (twin.clone(), at, why));
            }
            log.camera = Some((twin, data));
        }
        Ok(log)
    }

    /// Reads `path` only (not its camera twin).
    pub fn open_alone(path: &Path) -> Result<Self, ReadError> {
        let Checked { data, size, damage } = read_checked(path)?;
        Ok(LogFile {
            path: path.to_path_buf(),
            cut: (data.len() as u64) < size,
            data,
            camera: None,
            size,
            damage: damage.map(|(at, why)| (path.to_path_buf(), at, why)),
        })
    }

    /// The first damaged record (file, byte offset, what is wrong): the file is read up
    /// to it, as a file cut short there. `None` for a whole file or one that only ends
    /// early.
    pub fn damage(&self) -> Option<(&Path, usize, &str)> {
        self.damage
            .as_ref()
            .map(|(p, at, why)| (p.as_path(), *at, why.as_str()))
    }

    /// The path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The camera twin read with it, if any.
    pub fn camera_path(&self) -> Option<&Path> {
        self.camera.as_ref().map(|c| c.0.as_path())
    }

    fn parts(&self) -> impl Iterator<Item = (&Path, &[u8])> {
        std::iter::once((self.path.as_path(), self.data.as_slice())).chain(
            self.camera
                .as_ref()
                .map(|(p, d)| (p.as_path(), d.as_slice())),
        )
    }

    fn format_err(&self, e: impl std::fmt::Display) -> ReadError {
        ReadError::Format {
            file: self.path.clone(),
            reason: e.to_string(),
        }
    }

    /// The channels in the summaries of the file and its camera twin, each as
    /// (topic, message encoding, schema name, schema encoding, schema data). A file cut
    /// short has no summary: its channels are known only from its messages.
    pub fn summary_channels(&self) -> Vec<(String, String, String, String, Vec<u8>)> {
        let mut out: Vec<(String, String, String, String, Vec<u8>)> = Vec::new();
        for (_, d) in self.parts() {
            let Ok(Some(s)) = mcap::Summary::read(d) else {
                continue;
            };
            for c in s.channels.values() {
                if out.iter().any(|o| o.0 == c.topic) {
                    continue;
                }
                let (name, enc, data) = match &c.schema {
                    Some(sc) => (sc.name.clone(), sc.encoding.clone(), sc.data.to_vec()),
                    None => (String::new(), String::new(), Vec::new()),
                };
                out.push((c.topic.clone(), c.message_encoding.clone(), name, enc, data));
            }
        }
        out.sort();
        out
    }

    /// Whether the file (and its camera twin) has its summary and footer.
    pub fn is_complete(&self) -> bool {
        self.parts()
            .all(|(_, d)| matches!(mcap::Summary::read(d), Ok(Some(_))))
    }

    /// The messages in log time order (each file's in file order, the file and its
    /// camera twin merged), read lazily (one chunk decompressed at a time), up to the
    /// last intact record of a file that was cut short ([`Messages::clean_end`]).
    pub fn messages(&self) -> Result<Messages<'_>, ReadError> {
        let mut streams = Vec::new();
        for (path, data) in self.parts() {
            let stream = mcap::MessageStream::new_with_options(
                data,
                enumset::enum_set!(Options::IgnoreEndMagic),
            )
            .map_err(|e| ReadError::Format {
                file: path.to_path_buf(),
                reason: e.to_string(),
            })?;
            streams.push(Stream {
                stream,
                head: None,
                done: false,
            });
        }
        Ok(Messages {
            streams,
            clean_end: !self.cut,
        })
    }

    /// Calls `f` for every message in file order, reading up to the last intact record
    /// of a file that was cut short. Returns how many messages were read and whether
    /// the end was clean.
    pub fn for_each(
        &self,
        mut f: impl FnMut(&LoggedMessage<'_>),
    ) -> Result<(u64, bool), ReadError> {
        let mut msgs = self.messages()?;
        let mut n = 0;
        for m in msgs.by_ref() {
            f(&m.as_logged());
            n += 1;
        }
        Ok((n, msgs.clean_end()))
    }

    /// Topics, counts, times.
    pub fn info(&self) -> Result<LogInfo, ReadError> {
        let mut info = LogInfo {
            complete: self.is_complete(),
            size: self.size,
            ..Default::default()
        };
        self.for_each(|m| {
            let t = info
                .topics
                .entry(m.topic.to_string())
                .or_insert_with(|| TopicInfo {
                    schema: m.schema.to_string(),
                    first_ns: m.log_time_ns,
                    ..Default::default()
                });
            t.count += 1;
            t.first_ns = t.first_ns.min(m.log_time_ns);
            t.last_ns = t.last_ns.max(m.log_time_ns);
            t.bytes += m.data.len() as u64;
        })?;
        Ok(info)
    }
}

struct Stream<'a> {
    stream: mcap::MessageStream<'a>,
    head: Option<mcap::Message<'a>>,
    done: bool,
}

impl<'a> Stream<'a> {
    /// Fills `head`; false once the stream is done. Sets `*clean = false` at a damaged
    /// record.
    fn fill(&mut self, clean: &mut bool) -> bool {
        if self.head.is_none() && !self.done {
            match self.stream.next() {
                Some(Ok(m)) => self.head = Some(m),
                // A truncated file ends in a damaged record: everything before it counts.
                Some(Err(_)) => {
                    *clean = false;
                    self.done = true;
                }
                None => self.done = true,
            }
        }
        self.head.is_some()
    }
}

/// The messages of a [`LogFile`] in log time order ([`LogFile::messages`]).
pub struct Messages<'a> {
    streams: Vec<Stream<'a>>,
    clean_end: bool,
}

impl std::fmt::Debug for Messages<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Messages")
            .field("clean_end", &self.clean_end)
            .field("files", &self.streams.len())
            .finish_non_exhaustive()
    }
}

impl Messages<'_> {
    /// False once the iteration stopped at a damaged record (a file cut short: everything
    /// before it was read).
    pub fn clean_end(&self) -> bool {
        self.clean_end
    }
}

impl<'a> Iterator for Messages<'a> {
    type Item = StreamedMessage<'a>;

    fn next(&mut self) -> Option<StreamedMessage<'a>> {
        let mut best: Option<(usize, u64)> = None;
        for (i, s) in self.streams.iter_mut().enumerate() {
            if s.fill(&mut self.clean_end)
                && let Some(m) = &s.head
                && best.is_none_or(|(_, t)| m.log_time < t)
            {
                best = Some((i, m.log_time));
            }
        }
        let (i, _) = best?;
        self.streams[i].head.take().map(StreamedMessage)
    }
}

/// One message from [`Messages`] (owns its data when its chunk was compressed).
#[derive(Debug, Clone)]
pub struct StreamedMessage<'a>(mcap::Message<'a>);

impl StreamedMessage<'_> {
    /// MCAP topic.
    pub fn topic(&self) -> &str {
        &self.0.channel.topic
    }
    /// Log time, ns.
    pub fn log_time_ns(&self) -> u64 {
        self.0.log_time
    }
    /// The serialized (CDR) message.
    pub fn data(&self) -> &[u8] {
        &self.0.data
    }
    /// The channel's message encoding (`cdr`, `json`).
    pub fn message_encoding(&self) -> &str {
        &self.0.channel.message_encoding
    }
    /// The channel's schema: (name, encoding, data); empty without one.
    pub fn schema(&self) -> (&str, &str, &[u8]) {
        match &self.0.channel.schema {
            Some(s) => (s.name.as_str(), s.encoding.as_str(), &s.data),
            None => ("", "", &[]),
        }
    }
    /// As a [`LoggedMessage`].
    pub fn as_logged(&self) -> LoggedMessage<'_> {
        let m = &self.0;
        LoggedMessage {
            topic: &m.channel.topic,
            schema: m
                .channel
                .schema
                .as_ref()
                .map(|s| s.name.as_str())
                .unwrap_or(""),
            log_time_ns: m.log_time,
            publish_time_ns: m.publish_time,
            data: &m.data,
        }
    }
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq)]
pub struct RecoverReport {
    /// Messages kept.
    pub messages: u64,
    /// Last log time kept, ns.
    pub last_ns: u64,
    /// Whether the input was already complete (then it is left as it is).
    pub was_complete: bool,
    /// Where the original bytes were kept (`FILE.mcap.orig`): a recovered file holds
    /// only what could be read, so what could not is never thrown away.
    pub original: Option<std::path::PathBuf>,
}

/// Rewrites a file cut short (crash, power loss, full disk) into a complete MCAP with
/// every message up to the last intact record, in place (through a temporary file and
/// a rename, so the original survives a failure); the original bytes are kept beside
/// it as `FILE.mcap.orig`. A complete file is left untouched.
pub fn recover(path: &Path) -> Result<RecoverReport, ReadError> {
    let log = LogFile::open_alone(path)?;
    let was_complete = log.is_complete();
    if was_complete {
        let messages = mcap::Summary::read(&log.data)
            .ok()
            .flatten()
            .and_then(|s| s.stats)
            .map_or(0, |st| st.message_count);
        return Ok(RecoverReport {
            messages,
            last_ns: 0,
            was_complete,
            original: None,
        });
    }
    let tmp = path.with_extension("mcap.recovering");
    let io = |source| ReadError::Io {
        file: tmp.clone(),
        source,
    };
    let fmt = |e: mcap::McapError| ReadError::Format {
        file: tmp.clone(),
        reason: e.to_string(),
    };
    let out = std::fs::File::create(&tmp).map_err(io)?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .compression(Some(mcap::Compression::Zstd))
        .create(std::io::BufWriter::new(out))
        .map_err(fmt)?;
    let mut channels: BTreeMap<String, u16> = BTreeMap::new();
    let mut report = RecoverReport {
        messages: 0,
        last_ns: 0,
        was_complete,
        original: None,
    };
    let stream = mcap::MessageStream::new_with_options(
        &log.data,
        enumset::enum_set!(Options::IgnoreEndMagic),
    )
    .map_err(|e| log.format_err(e))?;
    for m in stream {
        let Ok(m) = m else { break };
        let id = match channels.get(&m.channel.topic) {
            Some(id) => *id,
            None => {
                let schema_id = match &m.channel.schema {
                    Some(s) => w.add_schema(&s.name, &s.encoding, &s.data).map_err(fmt)?,
                    None => 0,
                };
                let id = w
                    .add_channel(
                        schema_id,
                        &m.channel.topic,
                        &m.channel.message_encoding,
                        &m.channel.metadata,
                    )
                    .map_err(fmt)?;
                channels.insert(m.channel.topic.clone(), id);
                id
            }
        };
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &m.data,
        )
        .map_err(fmt)?;
        report.messages += 1;
        report.last_ns = report.last_ns.max(m.log_time);
    }
    w.finish().map_err(fmt)?;
    drop(w);
    drop(log);
    if report.messages == 0 {
        // Nothing readable: the file is left as it is (it may be something else).
        let _ = std::fs::remove_file(&tmp);
        return Err(ReadError::Format {
            file: path.to_path_buf(),
            reason: "no readable message in it: left as it is".into(),
        });
    }
    let orig = path.with_extension("mcap.orig");
    let mv = |from: &Path, to: &Path| {
        std::fs::rename(from, to).map_err(|source| ReadError::Io {
            file: to.to_path_buf(),
            source,
        })
    };
    mv(path, &orig)?;
    mv(&tmp, path)?;
    report.original = Some(orig);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 64 KiB of noise, with and without the MCAP magic in front: refused, not touched.
    #[test]
    fn recover_never_rewrites_what_it_cannot_read() {
        let dir = tempfile::tempdir().unwrap();
        let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
        let noise: Vec<u8> = (0..65_536)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 24) as u8
            })
            .collect();
        let mut with_magic = mcap::MAGIC.to_vec();
        with_magic.extend_from_slice(&noise);
        for (name, bytes) in [("noise.mcap", &noise), ("magic.mcap", &with_magic)] {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            assert!(recover(&p).is_err(), "{name}");
            assert_eq!(&std::fs::read(&p).unwrap(), bytes, "{name} was changed");
            assert!(!p.with_extension("mcap.orig").exists());
            assert!(!p.with_extension("mcap.recovering").exists());
        }
    }
}
