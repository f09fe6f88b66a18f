//! Reading recordings, whole or cut short.
//!
//! Files are read front to back without the summary (a crash leaves none): every complete
//! chunk is recovered, chunk CRCs are checked before any of a chunk's messages is handed
//! out, and a torn last record ends the read with [`ReadEnd::Truncated`] instead of an error.

use std::{
    collections::BTreeMap,
    fs::File,
    io::BufReader,
    ops::ControlFlow,
    path::{Path, PathBuf},
};

use mcap::sans_io::LinearReaderOptions;

use crate::error::RecorderError;

/// How a read ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ReadEnd {
    /// Through the footer and the end magic.
    Complete,
    /// Stopped at a torn or missing record (a recording interrupted by a crash).
    Truncated(String),
    /// The callback asked to stop.
    Stopped,
}

/// Calls `on_message` for each message in file order.
pub fn for_each_message(
    path: &Path,
    mut on_message: impl FnMut(mcap::Message<'static>) -> ControlFlow<()>,
) -> Result<(u64, ReadEnd), RecorderError> {
    let file = File::open(path).map_err(|e| RecorderError::io(path, e))?;
    let options = LinearReaderOptions::default().with_prevalidate_chunk_crcs(true).with_validate_data_section_crc(true);
    let reader = mcap::io::MessageReader::new_with_options(BufReader::with_capacity(1 << 20, file), options);
    let mut n = 0_u64;
    for item in reader {
        match item {
            Ok(message) => {
                n += 1;
                if on_message(message).is_break() {
                    return Ok((n, ReadEnd::Stopped));
                }
            }
            // Nothing readable at all is not a recording; a tail that is, is a recovery.
            Err(e) if n == 0 && !has_magic(path) => return Err(RecorderError::mcap(path, e)),
            Err(e) => return Ok((n, ReadEnd::Truncated(e.to_string()))),
        }
    }
    Ok((n, ReadEnd::Complete))
}

fn has_magic(path: &Path) -> bool {
    use std::io::Read as _;
    let mut head = [0_u8; 8];
    File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok() && head == mcap::MAGIC
}

/// Message counts per topic, and how the read ended.
pub fn count_by_topic(path: &Path) -> Result<(BTreeMap<String, u64>, ReadEnd), RecorderError> {
    let mut counts = BTreeMap::new();
    let (_, end) = for_each_message(path, |m| {
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
        ControlFlow::Continue(())
    })?;
    Ok((counts, end))
}

/// The non-message records of a file: attachments, metadata, and whether it has a summary.
#[derive(Debug, Clone, Default)]
pub struct Overview {
    pub path: PathBuf,
    /// (name, media type, bytes)
    pub attachments: Vec<(String, String, Vec<u8>)>,
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Whether the file ends with a footer (it was finished, not cut short).
    pub complete: bool,
}

/// Scans the records of a file (read whole into memory; fine for the attachment and metadata
/// records at its start, and for tests).
pub fn overview(path: &Path) -> Result<Overview, RecorderError> {
    let bytes = std::fs::read(path).map_err(|e| RecorderError::io(path, e))?;
    let reader = mcap::read::LinearReader::new_with_options(&bytes, mcap::read::Options::IgnoreEndMagic.into())
        .map_err(|e| RecorderError::mcap(path, e))?;
    let mut out = Overview { path: path.to_owned(), ..Overview::default() };
    for record in reader {
        match record {
            Ok(mcap::records::Record::Attachment { header, data, .. }) => {
                out.attachments.push((header.name, header.media_type, data.into_owned()));
            }
            Ok(mcap::records::Record::Metadata(m)) => out.metadata.push((m.name, m.metadata)),
            Ok(mcap::records::Record::Footer(_)) => out.complete = true,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(out)
}

/// The `.mcap` files of a directory, sorted by name.
pub fn recordings_in(dir: &Path) -> Result<Vec<PathBuf>, RecorderError> {
    let mut out: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| RecorderError::io(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    out.sort();
    Ok(out)
}
