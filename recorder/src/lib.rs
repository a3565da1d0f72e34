//! The recorder's library: every message of a run to one MCAP file.
//!
//! [`McapSink`] is a [`MessageSink`]: `rig sim` hands it messages in-process, the recorder process
//! hands it what it receives. Messages are JSON (floats round-trip bit for bit), one channel per
//! topic, in zstd chunks written whole: the writer does not seek, so a killed recorder leaves only
//! whole chunks behind, and [`McapSink::flush`] closes a chunk.
//!
//! Clocks: in realtime, `log_time` is the receive time and `publish_time` the producer's stamp,
//! both CLOCK_MONOTONIC mapped to UTC at run start; in `rig sim` and lockstep both are run start
//! plus sim time. The MCAP sequence is the producer's (low 32 bits; the payload keeps all 64).

use std::collections::BTreeMap;
use std::io::Write;

use mcap::records::MessageHeader;
use mcap::write::NoSeek;
use rig_contract::msg::*;
use rig_contract::sink::MessageSink;
use rig_contract::topic;
use serde::Serialize;

/// Why the log could not be written.
#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("cannot write the log: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("cannot encode a `{topic}` message: {source}")]
    Encode { topic: String, source: serde_json::Error },
}

/// How message stamps become MCAP times.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimeBase {
    /// `rig sim` and lockstep: run start (UTC ns) plus sim time.
    Sim { start_utc_ns: u64 },
    /// Realtime: monotonic stamps mapped to UTC through `(t0_mono_ns, t0_utc_ns)`.
    Monotonic { t0_mono_ns: u64, t0_utc_ns: u64 },
}

impl TimeBase {
    fn map(&self, header: &Header, receive_mono_ns: u64) -> (u64, u64) {
        match *self {
            TimeBase::Sim { start_utc_ns } => (start_utc_ns + header.sim_time_ns, start_utc_ns + header.sim_time_ns),
            TimeBase::Monotonic { t0_mono_ns, t0_utc_ns } => {
                let utc = |m: u64| (t0_utc_ns as i128 + m as i128 - t0_mono_ns as i128).max(0) as u64;
                let publish = if header.mono_time_ns > 0 { utc(header.mono_time_ns) } else { utc(receive_mono_ns) };
                (utc(receive_mono_ns.max(1)), publish)
            }
        }
    }
}

/// Writes messages to MCAP.
pub struct McapSink<W: Write> {
    writer: mcap::Writer<NoSeek<W>>,
    channels: BTreeMap<String, u16>,
    time: TimeBase,
    receive_mono_ns: u64,
    error: Option<RecordError>,
    written: u64,
}

impl<W: Write> McapSink<W> {
    /// A sink writing to `w` (a file, or a `Vec<u8>` in tests).
    pub fn new(w: W, time: TimeBase) -> Result<Self, RecordError> {
        let writer = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .profile("")
            .library(concat!("rig ", env!("CARGO_PKG_VERSION")))
            .disable_seeking(true)
            .chunk_size(Some(1 << 20))
            .create(NoSeek::new(w))?;
        Ok(Self { writer, channels: BTreeMap::new(), time, receive_mono_ns: 0, error: None, written: 0 })
    }

    /// The receive time of the messages that follow (realtime).
    pub fn set_receive_time(&mut self, mono_ns: u64) {
        self.receive_mono_ns = mono_ns;
    }

    /// Writes one message on `topic`.
    pub fn write<T: Serialize>(&mut self, topic: &str, header: &Header, msg: &T) -> Result<(), RecordError> {
        let id = match self.channels.get(topic) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_channel(0, topic, "json", &BTreeMap::new())?;
                self.channels.insert(topic.to_string(), id);
                id
            }
        };
        let data =
            serde_json::to_vec(msg).map_err(|source| RecordError::Encode { topic: topic.to_string(), source })?;
        let (log_time, publish_time) = self.time.map(header, self.receive_mono_ns);
        self.writer.write_to_known_channel(
            &MessageHeader { channel_id: id, sequence: header.seq as u32, log_time, publish_time },
            &data,
        )?;
        self.written += 1;
        Ok(())
    }

    /// Writes file-level metadata (the scenario, the revision, the settings in effect).
    pub fn metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<(), RecordError> {
        self.writer.write_metadata(&mcap::records::Metadata { name: name.to_string(), metadata: entries })?;
        Ok(())
    }

    /// Closes the current chunk: everything so far survives a crash.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer.flush()?;
        Ok(())
    }

    /// Finishes the file (summary and index).
    pub fn finish(mut self) -> Result<u64, RecordError> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.writer.finish()?;
        Ok(self.written)
    }

    /// The first error a [`MessageSink`] call hit (they cannot return one).
    pub fn take_error(&mut self) -> Option<RecordError> {
        self.error.take()
    }

    pub fn messages_written(&self) -> u64 {
        self.written
    }

    fn sink<T: Serialize>(&mut self, topic: &str, header: &Header, msg: &T) {
        if self.error.is_none()
            && let Err(e) = self.write(topic, header, msg)
        {
            self.error = Some(e);
        }
    }
}

impl<W: Write> MessageSink for McapSink<W> {
    fn plant_state(&mut self, m: &PlantState) {
        self.sink(topic::PLANT_STATE, &m.header, m);
    }
    fn actuation(&mut self, m: &Actuation) {
        self.sink(topic::PLANT_ACTUATION, &m.header, m);
    }
    fn rotor_command(&mut self, m: &RotorCommand) {
        self.sink(topic::ROTOR_COMMAND, &m.header, m);
    }
    fn attitude_internals(&mut self, m: &AttitudeInternals) {
        self.sink(topic::ATTITUDE_INTERNALS, &m.header, m);
    }
    fn attitude_setpoint(&mut self, m: &AttitudeSetpoint) {
        self.sink(topic::ATTITUDE_SETPOINT, &m.header, m);
    }
    fn position_internals(&mut self, m: &PositionInternals) {
        self.sink(topic::POSITION_INTERNALS, &m.header, m);
    }
    fn reference(&mut self, m: &Reference) {
        self.sink(topic::REFERENCE, &m.header, m);
    }
    fn loop_timing(&mut self, m: &LoopTiming) {
        let t = Role::from_u32(m.role).map_or_else(|| "timing/unknown".to_string(), topic::timing);
        self.sink(&t, &m.header, m);
    }
    fn machine_stats(&mut self, m: &MachineStats) {
        let t = Role::from_u32(m.role).map_or_else(|| "stats/unknown".to_string(), topic::stats);
        self.sink(&t, &m.header, m);
    }
    fn run_event(&mut self, m: &RunEvent) {
        self.sink(topic::EVENTS, &m.header, m);
    }
}

/// Reads back the messages of one topic from an MCAP file's bytes, decoded.
pub fn read_topic<T: serde::de::DeserializeOwned>(mcap_bytes: &[u8], topic: &str) -> Result<Vec<T>, String> {
    let mut out = vec![];
    for m in mcap::MessageStream::new(mcap_bytes).map_err(|e| e.to_string())? {
        let m = m.map_err(|e| e.to_string())?;
        if m.channel.topic == topic {
            out.push(serde_json::from_slice(&m.data).map_err(|e| e.to_string())?);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_is_bit_exact() {
        let mut buf = Vec::new();
        let states: Vec<PlantState> = (0..100u64)
            .map(|i| PlantState {
                header: Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 0 },
                position_m: [0.1 * i as f64, 1.0 / 3.0, std::f64::consts::PI * i as f64],
                euler_rad: [1e-300, -0.0, 5e-324],
                ..Default::default()
            })
            .collect();
        {
            let mut sink = McapSink::new(&mut buf, TimeBase::Sim { start_utc_ns: 1_700_000_000_000_000_000 }).unwrap();
            for s in &states {
                sink.plant_state(s);
            }
            sink.finish().unwrap();
        }
        let back: Vec<PlantState> = read_topic(&buf, topic::PLANT_STATE).unwrap();
        assert_eq!(back.len(), states.len());
        for (a, b) in states.iter().zip(&back) {
            assert_eq!(a.position_m.map(f64::to_bits), b.position_m.map(f64::to_bits));
            assert_eq!(a.euler_rad.map(f64::to_bits), b.euler_rad.map(f64::to_bits));
        }
    }
}
