//! One MCAP file being written: schemas, channels, attachments, metadata, messages.
//!
//! Every protobuf type gets one schema (encoding `protobuf`, data = the contract's
//! `FileDescriptorSet`), every key one channel (message encoding `protobuf`, metadata: QoS and
//! publishing site). The file starts with the attachments (robot model, configuration) and a
//! `recording` metadata record, so a file cut short by a crash still carries them.

use std::{
    collections::{BTreeMap, HashMap},
    fs::File,
    io::BufWriter,
    path::{Path, PathBuf},
};

use crate::{channels::StreamInfo, config::RecorderConfig, error::RecorderError, recorder::RecordingContext};

pub struct McapFile {
    writer: mcap::Writer<BufWriter<File>>,
    path: PathBuf,
    schemas: HashMap<&'static str, u16>,
    channels: HashMap<String, u16>,
    messages: u64,
    /// A second handle on the file for `fsync` (the writer owns the first).
    sync_handle: Option<File>,
}

impl std::fmt::Debug for McapFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "McapFile({}, {} messages)", self.path.display(), self.messages)
    }
}

fn media_type(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()) {
        Some("urdf" | "xml") => "application/xml",
        Some("toml") => "application/toml",
        Some("json" | "json5") => "application/json",
        _ => "application/octet-stream",
    }
}

impl McapFile {
    /// Creates `path` and writes the header, attachments and the `recording` metadata.
    pub fn create(
        path: &Path,
        config: &RecorderConfig,
        context: &RecordingContext,
        trial: Option<BTreeMap<String, String>>,
        now_ns: i64,
    ) -> Result<Self, RecorderError> {
        let file = File::create(path).map_err(|e| RecorderError::io(path, e))?;
        let sync_handle =
            if config.fsync { Some(file.try_clone().map_err(|e| RecorderError::io(path, e))?) } else { None };
        let writer = config
            .write_options()
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| RecorderError::mcap(path, e))?;
        let mut out = Self {
            writer,
            path: path.to_owned(),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            messages: 0,
            sync_handle,
        };
        let stamp = u64::try_from(now_ns).unwrap_or(0);
        let mut recording = BTreeMap::new();
        recording.insert("recorder_site".into(), context.site.as_str().to_owned());
        recording.insert("clock".into(), "log_time: arrival on the recorder's host clock (ns since the UNIX epoch); publish_time: the publisher's header stamp".into());
        recording.insert("software".into(), format!("teleop-recorder {}", env!("CARGO_PKG_VERSION")));
        recording.insert("started_utc".into(), crate::naming::utc_stamp(now_ns));
        recording.insert("key_expr".into(), config.key_expr.clone());
        match &context.urdf {
            Some((name, bytes)) => {
                out.attach(name, media_type(Path::new(name)), bytes, stamp)?;
                recording.insert("urdf".into(), name.clone());
            }
            None => {
                recording.insert("urdf".into(), context.urdf_note.clone());
            }
        }
        if let Some((name, text)) = &context.config {
            out.attach(name, media_type(Path::new(name)), text.as_bytes(), stamp)?;
            recording.insert("config".into(), name.clone());
        }
        out.metadata("recording", recording)?;
        if let Some(trial) = trial {
            out.metadata("trial", trial)?;
        }
        Ok(out)
    }

    fn attach(&mut self, name: &str, media_type: &str, data: &[u8], stamp: u64) -> Result<(), RecorderError> {
        let attachment = mcap::Attachment {
            log_time: stamp,
            create_time: stamp,
            name: name.to_owned(),
            media_type: media_type.to_owned(),
            data: std::borrow::Cow::Borrowed(data),
        };
        self.writer.attach(&attachment).map_err(|e| RecorderError::mcap(&self.path, e))
    }

    pub fn metadata(&mut self, name: &str, metadata: BTreeMap<String, String>) -> Result<(), RecorderError> {
        self.writer
            .write_metadata(&mcap::records::Metadata { name: name.to_owned(), metadata })
            .map_err(|e| RecorderError::mcap(&self.path, e))
    }

    fn channel(&mut self, key: &str, info: &StreamInfo) -> Result<u16, RecorderError> {
        if let Some(&id) = self.channels.get(key) {
            return Ok(id);
        }
        let schema = match self.schemas.get(info.type_name) {
            Some(&id) => id,
            None => {
                let id = self
                    .writer
                    .add_schema(info.type_name, "protobuf", teleop_msgs::FILE_DESCRIPTOR_SET)
                    .map_err(|e| RecorderError::mcap(&self.path, e))?;
                self.schemas.insert(info.type_name, id);
                id
            }
        };
        let mut metadata = BTreeMap::new();
        metadata.insert("qos".into(), info.qos.as_str().to_owned());
        metadata.insert("site".into(), info.site.as_str().to_owned());
        let id = self
            .writer
            .add_channel(schema, key, "protobuf", &metadata)
            .map_err(|e| RecorderError::mcap(&self.path, e))?;
        self.channels.insert(key.to_owned(), id);
        Ok(id)
    }

    /// Writes one payload verbatim.
    pub fn write(
        &mut self,
        key: &str,
        info: &StreamInfo,
        sequence: u32,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecorderError> {
        let channel_id = self.channel(key, info)?;
        let header =
            mcap::records::MessageHeader { channel_id, sequence, log_time: log_time_ns, publish_time: publish_time_ns };
        self.writer.write_to_known_channel(&header, data).map_err(|e| RecorderError::mcap(&self.path, e))?;
        self.messages += 1;
        Ok(())
    }

    /// Closes the open chunk and hands it to the OS (and to the disk with `fsync`).
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        self.writer.flush().map_err(|e| RecorderError::mcap(&self.path, e))?;
        if let Some(file) = &self.sync_handle {
            file.sync_data().map_err(|e| RecorderError::io(&self.path, e))?;
        }
        Ok(())
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(PathBuf, u64), RecorderError> {
        self.writer.finish().map_err(|e| RecorderError::mcap(&self.path, e))?;
        let file = self.writer.into_inner().into_inner().map_err(|e| RecorderError::io(&self.path, e.into_error()))?;
        file.sync_all().map_err(|e| RecorderError::io(&self.path, e))?;
        Ok((self.path, self.messages))
    }

    #[must_use]
    pub fn messages(&self) -> u64 {
        self.messages
    }

    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }
}
