//! Where a [`McapSink`](crate::McapSink) also sends what it writes: a live view.
//!
//! The sink calls a [`LiveTap`] from the two places that create channels and write messages, so
//! a live client sees the same topics, schemas and JSON bytes as the file, derived topics
//! (`/tf`, `/pose`, `/log`) included. The trait keeps this crate free of any server: the
//! recorder process plugs `rig-live`'s server in; tests plug in a recording.

/// A channel as the MCAP file declares it: what a live client needs to decode its messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ChannelInfo<'a> {
    pub topic: &'a str,
    /// MCAP message encoding (`protobuf`, `json`).
    pub message_encoding: &'a str,
    pub schema_name: &'a str,
    /// MCAP schema encoding (`protobuf`: a FileDescriptorSet; `jsonschema`).
    pub schema_encoding: &'a str,
    pub schema: &'a [u8],
}

/// Receives every channel and message a [`McapSink`](crate::McapSink) writes. Both calls are on
/// the recorder's path: they must not block.
pub trait LiveTap: Send {
    /// Channel `id` (the MCAP's) was created as `info` says.
    fn channel(&mut self, id: u16, info: &ChannelInfo);
    /// A message of channel `id`, logged at `log_time_ns` (ns since the Unix epoch).
    fn offer(&mut self, id: u16, log_time_ns: u64, payload: &[u8]);
}

#[cfg(test)]
mod tests {
    use std::sync::{Arc, Mutex};

    use rig_contract::msg::*;
    use rig_contract::sink::MessageSink;

    use super::*;
    use crate::{McapSink, TimeBase};

    #[derive(Default)]
    struct Seen {
        channels: Vec<(u16, String, String, Vec<u8>)>,
        messages: Vec<(u16, u64, Vec<u8>)>,
    }

    struct Recording(Arc<Mutex<Seen>>);

    impl LiveTap for Recording {
        fn channel(&mut self, id: u16, info: &ChannelInfo) {
            let mut seen = self.0.lock().unwrap();
            seen.channels.push((id, info.topic.into(), info.schema_name.into(), info.schema.into()));
        }
        fn offer(&mut self, id: u16, log_time_ns: u64, payload: &[u8]) {
            self.0.lock().unwrap().messages.push((id, log_time_ns, payload.into()));
        }
    }

    #[test]
    fn the_tap_sees_every_channel_and_message_of_the_file_byte_for_byte() {
        // GIVEN a sink with a tap, fed states, commands, a run event (itself and /log) and a line of the recorder's own
        let seen = Arc::new(Mutex::new(Seen::default()));
        let mut buf = Vec::new();
        {
            let time = TimeBase::Monotonic { t0_mono_ns: 1_000, t0_utc_ns: 1_700_000_000_000_000_000 };
            let mut sink = McapSink::new(&mut buf, time).unwrap().with_live(Box::new(Recording(seen.clone())));
            for i in 0..3u64 {
                sink.set_receive_time(2_000 + i);
                let h = Header { seq: i, sim_time_ns: i * 1_000_000, mono_time_ns: 1_500 + i };
                sink.plant_state(&PlantState { header: h, position_m: [0.1, 0.2, 1.0 / 3.0], ..Default::default() });
                sink.rotor_command(&RotorCommand { header: h, ..Default::default() });
            }
            sink.run_event(&RunEvent::new(Header::default(), Role::Plant, event_kind::STARTED, 1, "hello"));
            sink.log(3, "a gap").unwrap();
            sink.finish().unwrap();
        }
        // THEN the tap saw exactly the file's channels, and its messages in the file's order
        let seen = seen.lock().unwrap();
        let summary = mcap::Summary::read(&buf).unwrap().expect("a summary");
        let mut file_channels: Vec<_> = summary
            .channels
            .values()
            .map(|c| {
                let s = c.schema.as_ref().expect("a schema");
                assert_eq!((c.message_encoding.as_str(), s.encoding.as_str()), ("protobuf", "protobuf"));
                (c.id, c.topic.clone(), s.name.clone(), s.data.to_vec())
            })
            .collect();
        file_channels.sort();
        let mut tap_channels = seen.channels.clone();
        tap_channels.sort();
        assert_eq!(tap_channels, file_channels);
        assert_eq!(tap_channels.len(), 4, "state, command, events, log: {tap_channels:?}");
        let file_messages: Vec<_> = mcap::MessageStream::new(&buf)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (m.channel.id, m.log_time, m.data.to_vec())
            })
            .collect();
        assert_eq!(seen.messages, file_messages);
        assert_eq!(seen.messages.len(), 3 * 2 + 2 + 1);
    }
}
