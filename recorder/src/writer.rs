//! Where [`crate::McapSink`]'s records go: the MCAP writer in the caller's thread, or a thread of
//! its own that owns the writer, so the MCAP framing and the zstd chunks run beside the caller
//! (`rig sim`: the flight and the messages' encoding) instead of after each of its messages.
//!
//! The thread gets messages in batches (one buffer of bytes, a header per message), in a bounded
//! queue: memory stays a few hundred kB whatever the rate, and a caller faster than the disk waits.
//! Records keep the caller's order, so the file is the very file the inline writer writes. The
//! first error ends the thread; the caller gets it at its next call that waits for the thread
//! (a channel's creation, a flush, the finish), and what was written before it stays in the file.

use std::collections::BTreeMap;
use std::io::Write;
use std::sync::mpsc;

use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use mcap::{McapError, McapResult};

use crate::RecordError;

/// Bytes of messages a batch collects before it goes to the writer's thread.
pub(crate) const BATCH_BYTES: usize = 128 << 10;
/// Batches in the queue to the writer's thread (memory: this many times `BATCH_BYTES`).
const QUEUE: usize = 4;

/// Messages on their way to the writer's thread.
#[derive(Default)]
struct Batch {
    data: Vec<u8>,
    /// Each message's header and the end of its bytes in `data`.
    messages: Vec<(MessageHeader, usize)>,
}

enum Op {
    Messages(Batch),
    Channel {
        schema_name: String,
        schema_encoding: String,
        schema: Vec<u8>,
        topic: String,
        message_encoding: String,
        metadata: BTreeMap<String, String>,
        id: mpsc::Sender<u16>,
    },
    Metadata(mcap::records::Metadata),
    Attach {
        time_ns: u64,
        name: String,
        media_type: String,
        data: Vec<u8>,
    },
    Flush(mpsc::Sender<()>),
    Finish,
}

/// The MCAP writer, here or in its own thread.
pub(crate) enum Out<W: Write> {
    Inline(Box<mcap::Writer<NoSeek<W>>>),
    Thread(WriterThread),
}

pub(crate) struct WriterThread {
    /// `None` once the thread ended (finished, or stopped by an error already returned).
    ops: Option<mpsc::SyncSender<Op>>,
    /// Emptied batches coming back, so a run allocates a handful of them.
    spare: mpsc::Receiver<Batch>,
    batch: Batch,
    thread: Option<std::thread::JoinHandle<McapResult<()>>>,
    /// The kind and text of the error that ended the thread, once returned: every later call
    /// says the same (a full disk stays a full disk, whichever call meets it first).
    first_error: Option<(std::io::ErrorKind, String)>,
}

impl<W: Write> Out<W> {
    /// Starts a thread that owns `writer` (whose header is already written).
    pub(crate) fn in_thread(mut writer: mcap::Writer<NoSeek<W>>) -> Result<Self, RecordError>
    where
        W: Send + 'static,
    {
        let (ops, rx) = mpsc::sync_channel::<Op>(QUEUE);
        let (give_back, spare) = mpsc::channel::<Batch>();
        let thread = std::thread::Builder::new()
            .name("log-writer".into())
            .spawn(move || -> McapResult<()> {
                for op in rx {
                    match op {
                        Op::Messages(mut b) => {
                            let mut start = 0;
                            for (header, end) in &b.messages {
                                writer.write_to_known_channel(header, &b.data[start..*end])?;
                                start = *end;
                            }
                            b.data.clear();
                            b.messages.clear();
                            // The caller may have gone (it finished); the batch is then dropped.
                            let _ = give_back.send(b);
                        }
                        Op::Channel { schema_name, schema_encoding, schema, topic, message_encoding, metadata, id } => {
                            let schema_id = writer.add_schema(&schema_name, &schema_encoding, &schema)?;
                            let _ = id.send(writer.add_channel(schema_id, &topic, &message_encoding, &metadata)?);
                        }
                        Op::Metadata(m) => writer.write_metadata(&m)?,
                        Op::Attach { time_ns, name, media_type, data } => writer.attach(&mcap::Attachment {
                            log_time: time_ns,
                            create_time: time_ns,
                            name,
                            media_type,
                            data: data.into(),
                        })?,
                        Op::Flush(done) => {
                            writer.flush()?;
                            let _ = done.send(());
                        }
                        Op::Finish => {
                            writer.finish()?;
                            return Ok(());
                        }
                    }
                }
                // The sink was dropped without finishing: the writer's own drop finishes the file,
                // as it does inline.
                Ok(())
            })
            .map_err(|e| RecordError::Mcap(McapError::Io(e)))?;
        Ok(Out::Thread(WriterThread {
            ops: Some(ops),
            spare,
            batch: Batch::default(),
            thread: Some(thread),
            first_error: None,
        }))
    }

    /// A channel on `topic` with its schema; its MCAP id.
    pub(crate) fn add_channel(
        &mut self,
        topic: &str,
        schema_name: &str,
        schema_encoding: &str,
        schema: &[u8],
        message_encoding: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<u16, RecordError> {
        match self {
            Out::Inline(w) => {
                let schema_id = w.add_schema(schema_name, schema_encoding, schema)?;
                Ok(w.add_channel(schema_id, topic, message_encoding, metadata)?)
            }
            Out::Thread(t) => {
                let (id, got) = mpsc::channel();
                t.send_batch()?;
                t.send(Op::Channel {
                    schema_name: schema_name.into(),
                    schema_encoding: schema_encoding.into(),
                    schema: schema.into(),
                    topic: topic.into(),
                    message_encoding: message_encoding.into(),
                    metadata: metadata.clone(),
                    id,
                })?;
                match got.recv() {
                    Ok(id) => Ok(id),
                    Err(_) => Err(t.ended()),
                }
            }
        }
    }

    pub(crate) fn write(&mut self, header: &MessageHeader, data: &[u8]) -> Result<(), RecordError> {
        match self {
            Out::Inline(w) => Ok(w.write_to_known_channel(header, data)?),
            Out::Thread(t) => {
                t.batch.data.extend_from_slice(data);
                t.batch.messages.push((*header, t.batch.data.len()));
                if t.batch.data.len() >= BATCH_BYTES {
                    t.send_batch()?;
                }
                Ok(())
            }
        }
    }

    pub(crate) fn metadata(&mut self, m: mcap::records::Metadata) -> Result<(), RecordError> {
        match self {
            Out::Inline(w) => Ok(w.write_metadata(&m)?),
            Out::Thread(t) => {
                t.send_batch()?;
                t.send(Op::Metadata(m))
            }
        }
    }

    pub(crate) fn attach(
        &mut self,
        name: &str,
        media_type: &str,
        time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        match self {
            Out::Inline(w) => Ok(w.attach(&mcap::Attachment {
                log_time: time_ns,
                create_time: time_ns,
                name: name.to_string(),
                media_type: media_type.to_string(),
                data: data.into(),
            })?),
            Out::Thread(t) => {
                t.send_batch()?;
                t.send(Op::Attach { time_ns, name: name.into(), media_type: media_type.into(), data: data.into() })
            }
        }
    }

    /// Closes the current chunk; in a thread, waits until it is written.
    pub(crate) fn flush(&mut self) -> Result<(), RecordError> {
        match self {
            Out::Inline(w) => Ok(w.flush()?),
            Out::Thread(t) => {
                let (done, flushed) = mpsc::channel();
                t.send_batch()?;
                t.send(Op::Flush(done))?;
                flushed.recv().map_err(|_| t.ended())
            }
        }
    }

    /// Writes the summary and the footer; in a thread, waits for it to end.
    pub(crate) fn finish(&mut self) -> Result<(), RecordError> {
        match self {
            Out::Inline(w) => {
                w.finish()?;
                Ok(())
            }
            Out::Thread(t) => {
                t.send_batch()?;
                t.send(Op::Finish)?;
                t.ops = None;
                t.join()
            }
        }
    }
}

impl WriterThread {
    fn send(&mut self, op: Op) -> Result<(), RecordError> {
        match &self.ops {
            Some(ops) if ops.send(op).is_ok() => Ok(()),
            _ => Err(self.ended()),
        }
    }

    fn send_batch(&mut self) -> Result<(), RecordError> {
        if self.batch.messages.is_empty() {
            return Ok(());
        }
        let next = self.spare.try_recv().unwrap_or_default();
        let full = std::mem::replace(&mut self.batch, next);
        self.send(Op::Messages(full))
    }

    /// Why the thread is gone: its error the first time, then that it stopped.
    fn ended(&mut self) -> RecordError {
        self.ops = None;
        match self.join() {
            Err(e) => {
                let kind = std::iter::successors(Some(&e as &dyn std::error::Error), |e| e.source())
                    .find_map(|e| e.downcast_ref::<std::io::Error>())
                    .map_or(std::io::ErrorKind::Other, std::io::Error::kind);
                self.first_error = Some((kind, e.to_string()));
                e
            }
            Ok(()) => {
                let (kind, first) = self.first_error.clone().unwrap_or((std::io::ErrorKind::Other, String::new()));
                let text = if first.is_empty() {
                    "the log's writer thread stopped after an earlier error".to_string()
                } else {
                    format!("the log's writer thread stopped after an earlier error: {first}")
                };
                RecordError::Mcap(McapError::Io(std::io::Error::new(kind, text)))
            }
        }
    }

    fn join(&mut self) -> Result<(), RecordError> {
        match self.thread.take().map(std::thread::JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(RecordError::Mcap(e)),
            Some(Err(_)) => {
                Err(RecordError::Mcap(McapError::Io(std::io::Error::other("the log's writer thread panicked"))))
            }
        }
    }
}

impl Drop for WriterThread {
    /// A sink dropped without finishing still leaves a finished file (the writer's own drop, in
    /// its thread), as the inline writer does; nothing is left half-written behind the caller.
    fn drop(&mut self) {
        if self.ops.is_some() {
            let _ = self.send_batch();
            self.ops = None;
            let _ = self.join();
        }
    }
}
