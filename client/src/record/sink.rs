//! The MCAP file: schemas and channels registered up front, messages written
//! in arrival order into zstd-compressed chunks, the chunk finished every
//! `flush_every` so a file cut off by `kill -9` keeps all earlier chunks, and
//! footer, summary and indexes written on [`Sink::finish`].

use super::{RecordError, foxglove};
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// One channel to register: topic, schema name, channel metadata.
#[derive(Debug, Clone)]
pub(crate) struct ChannelSpec {
    pub topic: String,
    pub schema: &'static str,
    pub metadata: BTreeMap<String, String>,
}

pub(crate) struct Sink {
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, u16>,
    sequence: u32,
}

fn mcap_err(e: mcap::McapError) -> RecordError {
    RecordError::Mcap(e.to_string())
}

impl Sink {
    /// Creates `path` and registers every channel of `specs`.
    pub(crate) fn create(path: &Path, specs: &[ChannelSpec], compress: bool) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|e| RecordError::Io { path: path.to_owned(), source: e })?;
        let opts = mcap::WriteOptions::new()
            .profile("")
            .library(concat!("ecofusion-client ", env!("CARGO_PKG_VERSION")))
            .compression(if compress { Some(mcap::Compression::Zstd) } else { None })
            // One compression thread: the recorder must not compete with the
            // service for the cores; a chunk is small.
            .compression_threads(0);
        let mut writer = opts.create(BufWriter::with_capacity(1 << 20, file)).map_err(mcap_err)?;
        let mut schemas: HashMap<&'static str, u16> = HashMap::new();
        let mut channels = HashMap::new();
        for spec in specs {
            let sid = match schemas.get(spec.schema) {
                Some(&id) => id,
                None => {
                    let body = foxglove::schema(spec.schema)
                        .ok_or_else(|| RecordError::Mcap(format!("no schema named {}", spec.schema)))?;
                    let data = serde_json::to_vec(&body).map_err(|e| RecordError::Encode(e.to_string()))?;
                    let id = writer.add_schema(spec.schema, foxglove::SCHEMA_ENCODING, &data).map_err(mcap_err)?;
                    schemas.insert(spec.schema, id);
                    id
                }
            };
            let cid =
                writer.add_channel(sid, &spec.topic, foxglove::MESSAGE_ENCODING, &spec.metadata).map_err(mcap_err)?;
            channels.insert(spec.topic.clone(), cid);
        }
        Ok(Self { writer, channels, sequence: 0 })
    }

    /// Writes one message on a registered topic.
    pub(crate) fn write(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) -> Result<(), RecordError> {
        let channel_id =
            *self.channels.get(topic).ok_or_else(|| RecordError::Mcap(format!("topic {topic} not registered")))?;
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer.write_to_known_channel(&header, data).map_err(mcap_err)
    }

    /// Finishes the current chunk and flushes it to the file.
    pub(crate) fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush().map_err(mcap_err)
    }

    /// Writes a metadata record (name and string pairs).
    pub(crate) fn metadata(&mut self, name: &str, pairs: BTreeMap<String, String>) -> Result<(), RecordError> {
        self.writer.write_metadata(&mcap::records::Metadata { name: name.into(), metadata: pairs }).map_err(mcap_err)
    }

    /// Writes the last chunk, the summary (schemas, channels, statistics,
    /// chunk and metadata indexes), the footer and the end magic, and flushes.
    pub(crate) fn finish(mut self) -> Result<u64, RecordError> {
        let summary = self.writer.finish().map_err(mcap_err)?;
        let mut inner = self.writer.into_inner();
        use std::io::Write;
        inner.flush().map_err(|e| RecordError::Mcap(format!("flush: {e}")))?;
        let file = inner.into_inner().map_err(|e| RecordError::Mcap(format!("flush: {}", e.error())))?;
        file.sync_all().map_err(|e| RecordError::Mcap(format!("sync: {e}")))?;
        Ok(summary.stats.map(|s| s.message_count).unwrap_or(0))
    }
}
