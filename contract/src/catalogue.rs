//! The message catalogue: every message and every topic of a rig, declared once.
//!
//! One invocation of [`catalogue!`] at the end of this file lists each message type (with what
//! it carries: finite-checked floats, its producer's role) and each topic (its name or name
//! family, its message type, the roles that may publish it, the [`sink::MessageSink`] method a
//! recorded topic is delivered to). Everything else is derived from that list:
//! - [`topic`]: one typed constant per topic ([`Topic<T>`], [`Family<T>`] for the per-process
//!   `timing/<role>` and `stats/<role>`), so a subscriber cannot pair a name with the wrong type;
//!   [`topic::RECORDED`] (what the recorder subscribes to, in drain order) and
//!   [`topic::visit`], which resolves a topic name to its typed topic (the report, the bridge);
//! - [`sink`]: the [`sink::MessageSink`] trait, [`sink::Tee`], and the blanket sink over
//!   [`sink::EveryMessage`] for consumers that treat every message alike (the MCAP writer);
//! - [`Message`]: type name, schema name, encoding, header, finiteness and producer of each type
//!   (the bus, the recorder, the bridge's byte layouts).
//!
//! Adding a recorded message: its struct in [`crate::msg`], one line in `messages`, one in
//! `recorded` (see `docs/decisions/0019-message-catalogue.md`).

use crate::msg::*;

/// How a message is encoded in the log. The catalogue's one choice for every recorded message
/// ([`ENCODING`]); the recorder implements each variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// Protobuf from the message's [`crate::fields::Fields`], a FileDescriptorSet per channel
    /// (docs/decisions/0021-log-encoding.md, 0033; floats round-trip bit for bit).
    Protobuf,
}

/// The encoding of every recorded message: change it here.
pub const ENCODING: Encoding = Encoding::Protobuf;

/// A message the rig's channels carry: plain data with a fixed `#[repr(C)]` layout.
///
/// # Safety
/// Implemented only by [`catalogue!`] for the layouts of [`crate::msg`]: `#[repr(C)]`, made of
/// integers and floats (and arrays and structs of them) with no implicit padding (the layout test
/// checks the sizes), so every bit pattern of the right length is a valid value and a message's
/// bytes may cross hosts unchanged (`rig-bridge`).
pub unsafe trait Message:
    iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend
    + Copy
    + std::fmt::Debug
    + PartialEq
    + crate::fields::Fields
    + serde::Serialize
    + serde::de::DeserializeOwned
    + Send
    + Sync
    + 'static
{
    /// The iceoryx2 type name (`rig::PlantState`), equal to the struct's `#[type_name]`.
    const TYPE_NAME: &'static str;
    /// The log's schema name (`rig.PlantState`).
    const SCHEMA_NAME: &'static str;
    /// How the log encodes it.
    const ENCODING: Encoding = ENCODING;

    fn header(&self) -> &Header;

    /// The header, to restamp (a bridge moving a remote host's stamps onto the simulator's clock).
    fn header_mut(&mut self) -> &mut Header;

    /// Whether every float is finite (messages without floats always are).
    fn all_finite(&self) -> bool {
        true
    }

    /// The role a message names as its producer (events, timing, stats, ready), if it names one.
    fn producer(&self) -> Option<Role> {
        None
    }
}

/// A message's bytes, as they are in memory (and on the bus).
pub fn to_bytes<T: Message>(m: &T) -> &[u8] {
    // SAFETY: `Message` types are plain old data without padding.
    unsafe { std::slice::from_raw_parts((m as *const T).cast::<u8>(), std::mem::size_of::<T>()) }
}

/// The message in `b`, if `b` has its size.
pub fn from_bytes<T: Message>(b: &[u8]) -> Option<T> {
    (b.len() == std::mem::size_of::<T>())
        // SAFETY: the length matches and every bit pattern is a valid `Message` value.
        .then(|| unsafe { std::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

/// How a topic's sequence numbers count.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Sequence {
    /// One producer counting from 0: a gap is a lost message.
    PerTopic,
    /// Several producers on one topic, each counting its own (events): gaps are per producer.
    PerProducer,
}

/// A topic's identity: equal keys, equal names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicKey {
    base: &'static str,
    instance: Option<Option<Role>>,
}

/// A typed topic: its name, its message type, who may publish it and, for a recorded topic, the
/// [`sink::MessageSink`] method its messages go to.
pub struct Topic<T> {
    base: &'static str,
    /// The process of a family's topic (`timing/<role>`); `None` for a fixed name.
    instance: Option<Option<Role>>,
    publishers: &'static [Role],
    sequence: Sequence,
    deliver: Option<fn(&T, &mut dyn sink::MessageSink)>,
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Topic<T> {}

impl<T> std::fmt::Debug for Topic<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Topic({})", self.name())
    }
}

impl<T> std::fmt::Display for Topic<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.name())
    }
}

impl<T> PartialEq for Topic<T> {
    fn eq(&self, other: &Self) -> bool {
        self.base == other.base && self.instance == other.instance
    }
}

impl<T: Message> Topic<T> {
    /// A topic outside the catalogue (a benchmark's or a test's own channel): nothing records it,
    /// anyone may publish it.
    pub const fn unlisted(name: &'static str) -> Self {
        Self { base: name, instance: None, publishers: &Role::ALL, sequence: Sequence::PerTopic, deliver: None }
    }
}

impl<T> Topic<T> {
    /// The channel name (`plant/state`, `timing/plant`); on the bus `rig/<run id>/<name>`, in logs
    /// `/<name>`.
    /// What tells this topic from every other without building its name (a writer's channel
    /// lookup per message).
    pub fn key(&self) -> TopicKey {
        TopicKey { base: self.base, instance: self.instance }
    }

    pub fn name(&self) -> String {
        match self.instance {
            None => self.base.to_string(),
            Some(Some(role)) => format!("{}/{}", self.base, role.name()),
            Some(None) => format!("{}/unknown", self.base),
        }
    }

    /// Whether `role` may publish on this topic. The bridge republishes what another host's
    /// processes published, so it may publish anything.
    pub fn may_publish(&self, role: Role) -> bool {
        role == Role::Bridge
            || match self.instance {
                Some(instance) => instance == Some(role),
                None => self.publishers.contains(&role),
            }
    }

    /// The roles that may publish it (besides the bridge).
    pub fn publishers(&self) -> Vec<Role> {
        match self.instance {
            Some(instance) => instance.into_iter().collect(),
            None => self.publishers.to_vec(),
        }
    }

    /// Whether a channel named `name` (`plant/state`, or as logged, `/plant/state`) is this topic.
    pub fn matches(&self, name: &str) -> bool {
        let name = name.strip_prefix('/').unwrap_or(name);
        match self.instance {
            None => name == self.base,
            Some(instance) => name
                .strip_prefix(self.base)
                .and_then(|r| r.strip_prefix('/'))
                .is_some_and(|r| instance.map_or("unknown", Role::name) == r),
        }
    }

    /// Whether `other` is this topic (whatever the type parameters say).
    pub fn is<U>(&self, other: &Topic<U>) -> bool {
        self.base == other.base && self.instance == other.instance
    }

    pub fn sequence(&self) -> Sequence {
        self.sequence
    }

    /// Whether the recorder logs it.
    pub fn is_recorded(&self) -> bool {
        self.deliver.is_some()
    }

    /// Hands `msg` to the sink method of this topic (nothing for a topic that is not recorded).
    pub fn deliver(&self, msg: &T, sink: &mut dyn sink::MessageSink) {
        if let Some(deliver) = self.deliver {
            deliver(msg, sink);
        }
    }
}

/// A family of topics, one per process: `timing/<role>`.
pub struct Family<T> {
    base: &'static str,
    publishers: &'static [Role],
    deliver: fn(&T, &mut dyn sink::MessageSink),
}

impl<T> Clone for Family<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Family<T> {}

impl<T> Family<T> {
    /// The topic of `role` (`timing/plant`).
    pub const fn of(&self, role: Role) -> Topic<T> {
        self.instance(Some(role))
    }

    /// The topic a message names its producer in (`timing/unknown` for a role this build does
    /// not know).
    pub const fn instance(&self, role: Option<Role>) -> Topic<T> {
        Topic {
            base: self.base,
            instance: Some(role),
            publishers: self.publishers,
            sequence: Sequence::PerTopic,
            deliver: Some(self.deliver),
        }
    }

    /// Every member: one topic per role that publishes one.
    pub fn members(&self) -> impl Iterator<Item = Topic<T>> + '_ {
        self.publishers.iter().map(|r| self.of(*r))
    }

    /// `timing`: the names are `timing/<role>`.
    pub fn base(&self) -> &'static str {
        self.base
    }
}

/// Something done with a topic whose type is known only at run time (by name): the report
/// decoding a logged channel, the bridge starting a forwarder, the recorder subscribing.
pub trait TopicVisitor {
    type Output;
    fn visit<T: Message>(self, topic: Topic<T>) -> Self::Output;
}

/// Declares the catalogue; invoked once, below. See the module docs.
macro_rules! catalogue {
    (
        messages { $( $ty:ident { $($trait_item:ident),* } )* }
        recorded { $(
            $(#[$rdoc:meta])*
            $rconst:ident: $rkind:ident $rty:ident = $rname:literal, by [$($rrole:ident),*],
                $rseq:ident, sink $sink:ident;
        )* }
        control { $( $(#[$cdoc:meta])* $cconst:ident: $cty:ident = $cname:literal, by [$($crole:ident),*]; )* }
    ) => {
        $(
            // SAFETY: the catalogue lists only the layouts of `crate::msg` (see `Message`).
            unsafe impl Message for $ty {
                const TYPE_NAME: &'static str = concat!("rig::", stringify!($ty));
                const SCHEMA_NAME: &'static str = concat!("rig.", stringify!($ty));
                fn header(&self) -> &Header {
                    &self.header
                }
                fn header_mut(&mut self) -> &mut Header {
                    &mut self.header
                }
                $( catalogue!(@item $trait_item); )*
            }
        )*

        /// Every topic, typed (see [`crate::catalogue`]).
        pub mod topic {
            use super::*;
            pub use super::{Family, Sequence, Topic, TopicVisitor, loop_state};

            $( catalogue!(@recorded $rkind $(#[$rdoc])* $rconst: $rty = $rname, [$($rrole),*], $rseq, $sink); )*
            $( $(#[$cdoc])* pub const $cconst: Topic<$cty> = Topic {
                base: $cname, instance: None, publishers: &[$(Role::$crole),*],
                sequence: Sequence::PerTopic, deliver: None,
            }; )*

            /// Names of the recorded topics and families, in the recorder's drain order (causes
            /// before effects); a family is listed as `timing/<role>`.
            pub const RECORDED: &[&str] = &[$( catalogue!(@listed $rkind $rname) ),*];

            /// Names of the run's plumbing topics (never logged).
            pub const PLUMBING: &[&str] = &[$( $cname ),*];

            /// Every message type: `(type name, size in bytes)`, for the bridge's layout check.
            pub fn layouts() -> Vec<(&'static str, usize)> {
                vec![$( (<$ty as Message>::TYPE_NAME, std::mem::size_of::<$ty>()) ),*]
            }

            /// Calls `visitor` with the typed topic of `name` (`plant/state`, `/timing/plant`);
            /// `None` for a name outside the catalogue.
            pub fn visit<V: TopicVisitor>(name: &str, visitor: V) -> Option<V::Output> {
                let name = name.strip_prefix('/').unwrap_or(name);
                $( catalogue!(@match $rkind name, $rconst, visitor); )*
                $( if name == $cname { return Some(visitor.visit($cconst)); } )*
                None
            }

            /// Calls `visitor` with every recorded topic (each family member), in drain order.
            // The pushes are one per catalogue line, some in loops: not a literal `vec![]`.
            #[allow(clippy::vec_init_then_push)]
            pub fn each_recorded<V: TopicVisitor + Clone>(visitor: V) -> Vec<V::Output> {
                let mut out = vec![];
                $( catalogue!(@each $rkind $rconst, visitor, out); )*
                out
            }
        }

        /// Where the messages of a run go: the summary, a recorder, a test.
        pub mod sink {
            use super::*;
            pub use super::{EveryMessage, Tee};

            /// Receives every recorded message of a run, in the order the schedule produced them.
            ///
            /// `rig sim` calls it in-process; on the rig the recorder calls it for what it
            /// receives. Every method defaults to doing nothing, so a sink implements only what
            /// it uses. One method per recorded topic (the catalogue's `sink` names).
            #[allow(unused_variables)]
            pub trait MessageSink {
                $( $(#[$rdoc])* fn $sink(&mut self, msg: &$rty) {} )*
            }

            impl<A: MessageSink + ?Sized, B: MessageSink + ?Sized> MessageSink for Tee<'_, A, B> {
                $( fn $sink(&mut self, msg: &$rty) { self.0.$sink(msg); self.1.$sink(msg); } )*
            }

            impl<S: EveryMessage> MessageSink for S {
                $( fn $sink(&mut self, msg: &$rty) {
                    self.message(catalogue!(@topic_of $rkind $rconst, msg), msg);
                } )*
            }

            /// The sink that drops everything (benchmarks, quick checks).
            impl MessageSink for () {}
        }
    };

    (@item finite) => {
        fn all_finite(&self) -> bool {
            AllFinite::all_finite(self)
        }
    };
    (@item producer) => {
        fn producer(&self) -> Option<Role> {
            Role::from_u32(self.role)
        }
    };

    (@recorded topic $(#[$doc:meta])* $c:ident: $ty:ident = $name:literal, [$($role:ident),*], $seq:ident, $sink:ident) => {
        $(#[$doc])*
        pub const $c: Topic<$ty> = Topic {
            base: $name, instance: None, publishers: &[$(Role::$role),*],
            sequence: Sequence::$seq, deliver: Some(|m, s| s.$sink(m)),
        };
    };
    (@recorded family $(#[$doc:meta])* $c:ident: $ty:ident = $name:literal, [$($role:ident),*], $seq:ident, $sink:ident) => {
        $(#[$doc])*
        pub const $c: Family<$ty> = Family {
            base: $name, publishers: &[$(Role::$role),*], deliver: |m, s| s.$sink(m),
        };
    };
    (@listed topic $name:literal) => { $name };
    (@listed family $name:literal) => { concat!($name, "/<role>") };
    (@match topic $n:ident, $c:ident, $v:ident) => {
        if $n == $c.base { return Some($v.visit($c)); }
    };
    (@match family $n:ident, $c:ident, $v:ident) => {
        if let Some(role) = $n.strip_prefix($c.base).and_then(|r| r.strip_prefix('/')) {
            return Some($v.visit($c.instance(Role::from_name(role))));
        }
    };
    (@each topic $c:ident, $v:ident, $out:ident) => { $out.push($v.clone().visit($c)); };
    (@each family $c:ident, $v:ident, $out:ident) => {
        for t in $c.members() { $out.push($v.clone().visit(t)); }
    };
    (@topic_of topic $c:ident, $m:ident) => { &topic::$c };
    (@topic_of family $c:ident, $m:ident) => { &topic::$c.instance($m.producer()) };
}

/// Forwards to two sinks, for a run that both summarises and records.
pub struct Tee<'a, A: ?Sized, B: ?Sized>(pub &'a mut A, pub &'a mut B);

/// A consumer that handles every recorded message alike, given its topic (the MCAP writer, a
/// test's recording): it is a [`sink::MessageSink`] through a blanket implementation.
pub trait EveryMessage {
    fn message<T: Message>(&mut self, topic: &Topic<T>, msg: &T);
}

/// The state topic the loops read: the estimate when the scenario's sensors feed them, the true
/// state otherwise.
pub fn loop_state(s: &crate::scenario::Scenario) -> Topic<PlantState> {
    if s.sensors.as_ref().is_some_and(|c| c.feed_loops) { topic::ESTIMATED_STATE } else { topic::PLANT_STATE }
}

catalogue! {
    // Every message type, once. `finite`: its floats are checked (a non-finite one is rejected,
    // never used or logged); `producer`: it names its producer's role.
    messages {
        PlantState { finite }
        Actuation {}
        RotorCommand { finite }
        AttitudeInternals { finite }
        AttitudeSetpoint { finite }
        PositionInternals { finite }
        Reference { finite }
        ImuSample { finite }
        PositionFix { finite }
        BatteryState { finite }
        LoopTiming { producer }
        MachineStats { producer }
        RunEvent { producer }
        RunControl {}
        Ready { producer }
        StepAck {}
        LoopRelease {}
        ClockOffset {}
    }
    // The topics the recorder logs, in its drain order (causes before effects): name, the roles
    // that may publish, how sequence numbers count, the sink method.
    recorded {
        /// [`Reference`], from the loop that owns the reference.
        REFERENCE: topic Reference = "position/reference", by [Position, Attitude], PerTopic, sink reference;
        /// [`PositionInternals`], from the position loop with every setpoint.
        POSITION_INTERNALS: topic PositionInternals = "position/internals", by [Position], PerTopic,
            sink position_internals;
        /// [`AttitudeSetpoint`], from the position loop (or the direct reference).
        ATTITUDE_SETPOINT: topic AttitudeSetpoint = "position/attitude_setpoint", by [Position, Attitude], PerTopic,
            sink attitude_setpoint;
        /// [`PlantState`], from the plant, every plant period.
        PLANT_STATE: topic PlantState = "plant/state", by [Plant], PerTopic, sink plant_state;
        /// [`PlantState`] as the estimator sees it (`[sensors]`), every plant period, with the
        /// true state's header: what the loops read when the scenario has sensors.
        ESTIMATED_STATE: topic PlantState = "estimator/state", by [Plant], PerTopic, sink estimated_state;
        /// [`BatteryState`], from the plant's pack (`[battery]`), at its rate.
        BATTERY: topic BatteryState = "battery/state", by [Plant], PerTopic, sink battery_state;
        /// [`ImuSample`], from the plant's sensors (`[sensors.imu]`), at the IMU's rate.
        IMU: topic ImuSample = "sensors/imu", by [Plant], PerTopic, sink imu_sample;
        /// [`PositionFix`], from the plant's sensors (`[sensors.position]`), at its rate.
        POSITION_FIX: topic PositionFix = "sensors/position", by [Plant], PerTopic, sink position_fix;
        /// [`AttitudeInternals`], from the attitude loop with every command.
        ATTITUDE_INTERNALS: topic AttitudeInternals = "attitude/internals", by [Attitude], PerTopic,
            sink attitude_internals;
        /// [`RotorCommand`], from the attitude loop.
        ROTOR_COMMAND: topic RotorCommand = "attitude/rotor_command", by [Attitude], PerTopic, sink rotor_command;
        /// [`Actuation`], from the plant, once per rotor command.
        PLANT_ACTUATION: topic Actuation = "plant/actuation", by [Plant], PerTopic, sink actuation;
        /// [`LoopTiming`] of one process: `timing/<role>`.
        TIMING: family LoopTiming = "timing", by [Plant, Attitude, Position, Recorder], PerTopic, sink loop_timing;
        /// [`MachineStats`] of one process: `stats/<role>`.
        STATS: family MachineStats = "stats", by [Plant, Attitude, Position, Recorder], PerTopic,
            sink machine_stats;
        /// [`ClockOffset`], from the remote host's bridge, every heartbeat (runs with `[remote]`).
        CLOCK_OFFSET: topic ClockOffset = "bridge/clock", by [Bridge], PerTopic, sink clock_offset;
        /// [`RunEvent`], from every process, each counting its own sequence.
        EVENTS: topic RunEvent = "run/events", by [Launcher, Plant, Attitude, Position, Recorder], PerProducer,
            sink run_event;
    }
    // The run's own plumbing: never logged.
    control {
        /// [`RunControl`], from the launcher. The launcher creates it; a process that finds no
        /// such service was given a run id that no launcher started.
        CONTROL: RunControl = "run/control", by [Launcher];
        /// [`Ready`], from each process to the launcher.
        READY: Ready = "run/ready", by [Plant, Attitude, Position, Recorder];
        /// [`StepAck`], from the recorder to the plant (lockstep).
        STEP_ACK: StepAck = "run/step_ack", by [Recorder];
        /// [`LoopRelease`], from the plant to the attitude loop, one per release (lockstep).
        ATTITUDE_RELEASE: LoopRelease = "attitude/release", by [Plant];
        /// [`LoopRelease`], from the plant to the position loop, one per release (lockstep).
        POSITION_RELEASE: LoopRelease = "position/release", by [Plant];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;

    fn derive_name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: `type_name` only returns the string given to the derive.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    struct Names;
    impl TopicVisitor for Names {
        type Output = (String, &'static str, &'static str);
        fn visit<T: Message>(self, topic: Topic<T>) -> Self::Output {
            (topic.name(), T::TYPE_NAME, derive_name::<T>())
        }
    }

    #[test]
    fn catalogue_names_match_the_derived_type_names_and_are_unique() {
        let layouts = topic::layouts();
        for (i, (a, _)) in layouts.iter().enumerate() {
            assert!(layouts[i + 1..].iter().all(|(b, _)| a != b), "{a} twice");
        }
        for name in topic::RECORDED.iter().map(|n| n.replace("<role>", "plant")).chain(["run/control".into()]) {
            let (resolved, listed, derived) = topic::visit(&name, Names).unwrap();
            assert_eq!(resolved, name);
            assert_eq!(listed, derived, "the catalogue's type name of {name} is not its #[type_name]");
        }
        assert!(topic::visit("plant/nothing", Names).is_none());
        assert_eq!(topic::visit("/timing/bogus", Names).unwrap().0, "timing/unknown");
    }

    #[test]
    fn every_recorded_topic_reaches_its_sink_method() {
        #[derive(Default)]
        struct Count(Vec<&'static str>);
        impl sink::MessageSink for Count {
            fn plant_state(&mut self, _: &PlantState) {
                self.0.push("plant_state");
            }
            fn estimated_state(&mut self, _: &PlantState) {
                self.0.push("estimated_state");
            }
        }
        let mut c = Count::default();
        topic::PLANT_STATE.deliver(&PlantState::default(), &mut c);
        topic::ESTIMATED_STATE.deliver(&PlantState::default(), &mut c);
        topic::CONTROL.deliver(&RunControl::default(), &mut c);
        assert_eq!(c.0, ["plant_state", "estimated_state"]);
    }

    #[test]
    fn publishers_are_checked_per_topic_and_per_family_member() {
        assert!(topic::PLANT_STATE.may_publish(Role::Plant));
        assert!(!topic::PLANT_STATE.may_publish(Role::Attitude));
        assert!(topic::PLANT_STATE.may_publish(Role::Bridge));
        assert!(topic::TIMING.of(Role::Attitude).may_publish(Role::Attitude));
        assert!(!topic::TIMING.of(Role::Attitude).may_publish(Role::Plant));
    }

    #[test]
    fn the_rig_guide_lists_every_topic_of_the_catalogue() {
        let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/guide/rig.md")).unwrap();
        let start = readme.find("- **Topics**").expect("docs/guide/rig.md's topic list");
        let end = start + readme[start..].find("\n- **").expect("the next bullet");
        let listed: Vec<&str> = readme[start..end].split('`').skip(1).step_by(2).collect();
        let mut listed: Vec<String> = listed.iter().map(|t| t.replace("<process>", "<role>")).collect();
        listed.retain(|t| t != "rig/<run id>/<topic>" && t != "rig_" && !t.contains('[') && !t.ends_with(".rs"));
        let mut catalogue: Vec<String> = topic::RECORDED.iter().chain(topic::PLUMBING).map(|t| t.to_string()).collect();
        listed.sort();
        catalogue.sort();
        assert_eq!(listed, catalogue, "docs/guide/rig.md's topic list differs from the catalogue");
    }

    #[test]
    fn bytes_round_trip() {
        let s = PlantState { step: 7, position_m: [1.0, -2.5, 10.0], cmd_seq: u64::MAX, ..Default::default() };
        let b = to_bytes(&s).to_vec();
        assert_eq!(from_bytes::<PlantState>(&b), Some(s));
        assert_eq!(from_bytes::<PlantState>(&b[1..]), None);
    }
}
