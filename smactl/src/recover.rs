//! `smactl recover DAMAGED FIXED`: salvage a recording whose writer was killed. Every message
//! of every complete chunk is copied (with its schema and channel) into a new, indexed file,
//! and so is every metadata record; the report says what was recovered and what was lost.

use serde::Serialize;
use std::collections::BTreeMap;
use std::path::Path;

/// What recovery found.
#[derive(Debug, Clone, Serialize)]
pub struct RecoverReport {
    /// The input ended properly (summary and footer present): nothing was lost.
    pub was_complete: bool,
    /// Messages copied.
    pub messages: u64,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Metadata records copied.
    pub metadata_records: usize,
    /// log_time of the first and last recovered message (ns).
    pub first_log_time_ns: u64,
    /// See `first_log_time_ns`.
    pub last_log_time_ns: u64,
    /// The recording's CLOCK_MONOTONIC / unix stamps at start (ns), to place
    /// `last_log_time_ns` on the wall clock: data after it, at most the recorder's 1 s flush
    /// interval, was lost.
    pub clock_stamps: Option<(u64, u128)>,
    /// Why reading stopped, when it did not reach a clean end.
    pub stopped_by: Option<String>,
}

/// Recover `input` into `output`.
pub fn recover(input: &Path, output: &Path) -> anyhow::Result<RecoverReport> {
    use mcap::read::Options;
    let all = std::fs::read(input).map_err(|e| anyhow::anyhow!("{}: {e}", input.display()))?;
    // never hand the mcap reader a chunk header that would make it reserve absurd memory
    let bytes = sma_recorder::safe_prefix(&all).to_vec();
    let was_complete = mcap::MessageStream::new(&bytes).map(|s| s.into_iter().all(|m| m.is_ok())).unwrap_or(false)
        && mcap::Summary::read(&bytes).ok().flatten().is_some();
    let mut out = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .chunk_size(Some(4 << 20))
        .create(std::io::BufWriter::new(std::fs::File::create(output).map_err(|e| anyhow::anyhow!("{}: {e}", output.display()))?))?;
    // metadata first (the recording's config, version, host)
    let mut metadata_records = 0;
    let mut stopped_by = None;
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(&bytes, Options::IgnoreEndMagic.into()) {
        for rec in reader {
            match rec {
                Ok(mcap::records::Record::Metadata(md)) => {
                    out.write_metadata(&md)?;
                    metadata_records += 1;
                }
                Ok(_) => {}
                Err(e) => {
                    stopped_by = Some(e.to_string());
                    break;
                }
            }
        }
    }
    let mut per_topic = BTreeMap::new();
    let (mut messages, mut first, mut last) = (0u64, u64::MAX, 0u64);
    let stream = mcap::MessageStream::new_with_options(&bytes, Options::IgnoreEndMagic | Options::ValidateChunkCrcs)?;
    for m in stream {
        match m {
            Ok(m) => {
                out.write(&m)?;
                messages += 1;
                first = first.min(m.log_time);
                last = last.max(m.log_time);
                *per_topic.entry(m.channel.topic.clone()).or_insert(0u64) += 1;
            }
            Err(e) => {
                if stopped_by.is_none() {
                    stopped_by = Some(e.to_string());
                }
                break;
            }
        }
    }
    out.finish()?;
    let clock_stamps = clock_stamps(&bytes);
    Ok(RecoverReport {
        was_complete,
        messages,
        per_topic,
        metadata_records,
        first_log_time_ns: if messages > 0 { first } else { 0 },
        last_log_time_ns: last,
        clock_stamps,
        stopped_by: if was_complete { None } else { stopped_by },
    })
}

/// The monotonic/unix clock stamps of the `recording` metadata.
fn clock_stamps(bytes: &[u8]) -> Option<(u64, u128)> {
    use mcap::read::Options;
    for rec in mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into()).ok()? {
        match rec {
            Ok(mcap::records::Record::Metadata(md)) if md.name == "recording" => {
                let mono = md.metadata.get("monotonic_ns_at_start").and_then(|v| v.parse::<u64>().ok())?;
                let unix = md.metadata.get("unix_ns_at_start").and_then(|v| v.parse::<u128>().ok())?;
                return Some((mono, unix));
            }
            Ok(_) => {}
            Err(_) => break,
        }
    }
    None
}
