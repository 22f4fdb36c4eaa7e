//! The MCAP file: [`McapSink`] writes one (zstd chunks, a summary with chunk and message
//! indexes and statistics), [`read_messages`] reads one back, complete or not.
//!
//! **Killed recorders:** chunks are built in memory and written whole (the writer never
//! seeks back), and [`McapSink::flush`] closes the chunk being built, so a recorder killed
//! at any moment leaves a file of complete chunks followed by at most one partly written one
//! and no summary. [`read_messages`] reads such a file from the start, record by record, and
//! stops at the first record it cannot read, reporting why: every message of every complete
//! chunk comes back.
//!
//! **Write errors** (a full disk, a lost mount): the first one is logged once with the file's
//! path and counted; the writer is then failed, and every later message is counted as lost.
//! Nothing is retried and nothing blocks; the fleet goes on.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::{Path, PathBuf};

use crate::channels::ChannelSpec;
use crate::schemas::{SCHEMA_ENCODING, SchemaId};

/// MCAP profile written in the header: none of the registered profiles (`ros1`, `ros2`)
/// applies to JSON channels.
pub const PROFILE: &str = "";

/// Uncompressed size at which a chunk is closed, bytes (besides [`McapSink::flush`]).
pub const CHUNK_SIZE_BYTES: u64 = 1024 * 1024;

/// Why a file could not be opened or read.
///
/// Each message says its cause itself and returns none as `source()`: printed as a chain
/// (anyhow's `{:#}`), a cause that is both said and returned is said twice.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be created or opened.
    #[error("{path}: {error}")]
    Open {
        /// The file.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The MCAP writer could not start.
    #[error("{path}: {error}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// Why.
        error: mcap::McapError,
    },
    /// The file does not start with MCAP's magic bytes: it is something else entirely.
    #[error("{} is not an MCAP file", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file is empty: a recorder killed before its first write leaves one.
    #[error("{} is empty: not an MCAP file, or a recording killed before its first write", path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
}

/// What a sink wrote, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SinkStats {
    /// Messages written (into chunks).
    pub messages: u64,
    /// Messages in chunks closed and handed to the OS: a killed recorder keeps these.
    pub messages_flushed: u64,
    /// Write errors (the first one fails the writer; later writes are not attempted).
    pub write_errors: u64,
    /// Messages not written because the writer had failed.
    pub lost: u64,
}

/// An MCAP file being written.
pub struct McapSink {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    schemas: HashMap<SchemaId, u16>,
    channels: HashMap<String, u16>,
    sequences: HashMap<u16, u32>,
    failed: bool,
    finished: bool,
    stats: SinkStats,
}

impl McapSink {
    /// Creates (or truncates) `path` and writes the MCAP header.
    pub fn create(path: &Path) -> Result<McapSink, FileError> {
        let file =
            File::create(path).map_err(|error| FileError::Open { path: path.into(), error })?;
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile(PROFILE)
            .chunk_size(Some(CHUNK_SIZE_BYTES))
            // Whole chunks only: a killed recorder leaves no half-patched chunk header.
            .disable_seeking(true)
            // Compress on the writer's own thread: no pool of zstd workers beside the fleet.
            .compression_threads(0);
        let writer = options
            .create(BufWriter::new(file))
            .map_err(|error| FileError::Mcap { path: path.into(), error })?;
        Ok(McapSink {
            path: path.into(),
            writer,
            schemas: HashMap::new(),
            channels: HashMap::new(),
            sequences: HashMap::new(),
            failed: false,
            finished: false,
            stats: SinkStats::default(),
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Counters so far.
    pub fn stats(&self) -> SinkStats {
        self.stats
    }

    /// Writes one message on `topic` (declaring its channel, and schema, the first time).
    /// Times are ns since the Unix epoch.
    pub fn write(
        &mut self,
        topic: &str,
        spec: &ChannelSpec,
        log_time_ns: u64,
        publish_time_ns: u64,
        payload: &[u8],
    ) {
        if self.failed {
            self.stats.lost += 1;
            return;
        }
        let result = self.channel_id(topic, spec).and_then(|channel_id| {
            let sequence = self.sequences.entry(channel_id).or_insert(0);
            *sequence = sequence.wrapping_add(1);
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence: *sequence,
                log_time: log_time_ns,
                publish_time: publish_time_ns,
            };
            self.writer.write_to_known_channel(&header, payload)
        });
        match result {
            Ok(()) => self.stats.messages += 1,
            Err(error) => {
                self.stats.lost += 1;
                self.fail(&error);
            }
        }
    }

    /// Closes the chunk being built and hands everything to the OS, so a killed recorder
    /// keeps it.
    pub fn flush(&mut self) {
        if self.failed || self.stats.messages == self.stats.messages_flushed {
            return;
        }
        match self.writer.flush() {
            Ok(()) => {
                self.stats.messages_flushed = self.stats.messages;
                tracing::debug!(
                    path = %self.path.display(),
                    messages_flushed = self.stats.messages_flushed,
                    "recording flushed"
                );
            }
            Err(error) => self.fail(&error),
        }
    }

    /// Writes the summary (schemas, channels, statistics, chunk indexes) and the footer.
    pub fn finish(mut self) -> SinkStats {
        self.finish_in_place();
        self.stats
    }

    fn finish_in_place(&mut self) {
        if self.finished {
            return;
        }
        self.finished = true;
        if self.failed {
            return;
        }
        match self.writer.finish() {
            Ok(_) => self.stats.messages_flushed = self.stats.messages,
            Err(error) => self.fail(&error),
        }
    }

    fn channel_id(&mut self, topic: &str, spec: &ChannelSpec) -> mcap::McapResult<u16> {
        if let Some(id) = self.channels.get(topic) {
            return Ok(*id);
        }
        let schema_id = match spec.schema {
            Some(schema) => match self.schemas.get(&schema) {
                Some(id) => *id,
                None => {
                    let data = schema.data();
                    let id =
                        self.writer.add_schema(schema.name(), SCHEMA_ENCODING, data.as_bytes())?;
                    self.schemas.insert(schema, id);
                    id
                }
            },
            None => 0,
        };
        let id =
            self.writer.add_channel(schema_id, topic, &spec.message_encoding, &BTreeMap::new())?;
        self.channels.insert(topic.to_owned(), id);
        Ok(id)
    }

    fn fail(&mut self, error: &mcap::McapError) {
        self.stats.write_errors += 1;
        if !self.failed {
            self.failed = true;
            tracing::error!(
                path = %self.path.display(),
                %error,
                "recording failed: nothing more is written to this file (later messages are \
                 counted as lost); the fleet goes on"
            );
        }
    }
}

impl Drop for McapSink {
    fn drop(&mut self) {
        // Finished files are closed properly however the sink goes away.
        self.finish_in_place();
    }
}

/// One message read back.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadMessage {
    /// Channel topic.
    pub topic: String,
    /// The channel's schema name (empty when schemaless).
    pub schema_name: String,
    /// The channel's message encoding.
    pub message_encoding: String,
    /// Receipt time, ns since the Unix epoch.
    pub log_time_ns: u64,
    /// The message's own time, ns since the Unix epoch.
    pub publish_time_ns: u64,
    /// The payload.
    pub data: Vec<u8>,
}

/// How a read ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReadEnd {
    /// The file is complete (summary and footer read).
    Complete,
    /// The file stops at a record that cannot be read (a recorder killed mid-chunk, a
    /// truncated copy): everything before it was read.
    Damaged(String),
}

/// Opens `path` for reading and checks that it is an MCAP file (its magic bytes; a file
/// shorter than them is accepted when it holds their start, as a recording cut short). What
/// `fleet play` and `fleet replay --mcap` check before anything else.
pub fn open_mcap(path: &Path) -> Result<File, FileError> {
    use std::io::{Read, Seek};
    let open_error = |error| FileError::Open { path: path.into(), error };
    let mut file = File::open(path).map_err(open_error)?;
    let mut start = Vec::with_capacity(mcap::MAGIC.len());
    (&mut file).take(mcap::MAGIC.len() as u64).read_to_end(&mut start).map_err(open_error)?;
    if start.is_empty() {
        return Err(FileError::Empty { path: path.into() });
    }
    if !mcap::MAGIC.starts_with(&start) {
        return Err(FileError::NotMcap { path: path.into() });
    }
    file.rewind().map_err(open_error)?;
    Ok(file)
}

/// Reads every message of `path` in file order and calls `on_message` with it; stops early
/// when `on_message` returns `false`. A file that cannot be opened, or is not MCAP
/// ([`open_mcap`]), is an error; a file that is damaged or unfinished is read up to its last
/// readable record.
pub fn read_messages(
    path: &Path,
    mut on_message: impl FnMut(ReadMessage) -> bool,
) -> Result<ReadEnd, FileError> {
    let file = open_mcap(path)?;
    for message in mcap::io::MessageReader::new(BufReader::new(file)) {
        match message {
            Ok(message) => {
                let read = ReadMessage {
                    topic: message.channel.topic.clone(),
                    schema_name: message
                        .channel
                        .schema
                        .as_ref()
                        .map(|schema| schema.name.clone())
                        .unwrap_or_default(),
                    message_encoding: message.channel.message_encoding.clone(),
                    log_time_ns: message.log_time,
                    publish_time_ns: message.publish_time,
                    data: message.data.into_owned(),
                };
                if !on_message(read) {
                    return Ok(ReadEnd::Complete);
                }
            }
            Err(error) => return Ok(ReadEnd::Damaged(error.to_string())),
        }
    }
    Ok(ReadEnd::Complete)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp_path(name: &str) -> PathBuf {
        std::env::temp_dir().join(format!("recorder-file-{}-{name}.mcap", std::process::id()))
    }

    #[test]
    fn a_file_reads_back_with_its_channels_and_times() {
        let path = temp_path("roundtrip");
        let mut sink = McapSink::create(&path).expect("create");
        let spec = ChannelSpec::json(SchemaId::Pose);
        for seq in 0..10_u64 {
            let payload = format!("{{\"seq\":{seq}}}");
            sink.write(
                "fleet/v1/robots/r0/pose",
                &spec,
                1_000 + seq,
                900 + seq,
                payload.as_bytes(),
            );
        }
        let stats = sink.finish();
        assert_eq!((stats.messages, stats.messages_flushed, stats.lost), (10, 10, 0));
        let mut read = Vec::new();
        let end = read_messages(&path, |message| {
            read.push(message);
            true
        })
        .expect("read");
        assert_eq!(end, ReadEnd::Complete);
        assert_eq!(read.len(), 10);
        assert_eq!(read[3].schema_name, "fleet.Pose");
        assert_eq!(read[3].message_encoding, "json");
        assert_eq!((read[3].log_time_ns, read[3].publish_time_ns), (1_003, 903));
        assert_eq!(read[3].data, b"{\"seq\":3}");
        let _ = std::fs::remove_file(&path);
    }

    /// A file that is not MCAP is said to be so, by name, before anything is read; a file cut
    /// short inside the magic bytes is a damaged recording. Fails if `/etc/passwd`-like text
    /// reads as a recording cut short (what it did: "Bad magic number").
    #[test]
    fn a_file_that_is_not_mcap_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("tmp");
        let text = dir.path().join("passwd");
        std::fs::write(&text, "root:x:0:0:root:/root:/bin/bash\n").expect("write");
        let empty = dir.path().join("empty.mcap");
        std::fs::write(&empty, "").expect("write");
        let cut = dir.path().join("cut.mcap");
        std::fs::write(&cut, &mcap::MAGIC[..3]).expect("write");
        let read = |path: &Path| read_messages(path, |_| true).map_err(|error| error.to_string());
        assert_eq!(read(&text), Err(format!("{} is not an MCAP file", text.display())));
        let said = read(&empty).expect_err("an empty file");
        assert!(said.starts_with(&format!("{} is empty", empty.display())), "{said}");
        assert!(matches!(read(&cut), Ok(ReadEnd::Damaged(_))), "{:?}", read(&cut));
        let absent = dir.path().join("absent.mcap");
        assert!(matches!(open_mcap(&absent), Err(FileError::Open { .. })));
    }

    #[test]
    fn a_full_disk_is_one_error_and_the_rest_is_counted_lost() {
        let mut sink = McapSink::create(Path::new("/dev/full")).expect("opens");
        let spec = ChannelSpec::json(SchemaId::Pose);
        for seq in 0..5_u64 {
            sink.write("t", &spec, seq, seq, b"{}");
            sink.flush();
        }
        let stats = sink.finish();
        assert_eq!(stats.write_errors, 1, "{stats:?}");
        assert_eq!(stats.messages_flushed, 0, "{stats:?}");
        assert_eq!(stats.messages + stats.lost, 5, "{stats:?}");
    }
}
