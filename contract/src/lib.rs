//! The contract between the processes of a rig: message layouts, topic names, the scenario schema.
//!
//! Everything two processes must agree on is defined here once and shared:
//! - [`msg`]: fixed-size `#[repr(C)]` payloads with explicit type names (iceoryx2's
//!   `ZeroCopySend`), the same values `rig sim` passes in-process;
//! - [`catalogue`]: every message and topic declared once, and what is derived from that: the
//!   typed topics ([`topic`]), the sink trait ([`sink::MessageSink`]), each message's names;
//! - [`fields`]: each message's fields listed at compile time (`#[derive(Fields)]`), what the
//!   log's codec walks;
//! - [`scenario`]: the typed TOML schema of a run, one module per part of the file (plant,
//!   laws, reference, rig, noise, sensors, events, verdicts, ...) each with its checks, run in
//!   order by [`scenario::Scenario::validate`];
//! - [`time`] and [`rng`]: integer-nanosecond time and keyed random streams, so every process
//!   and every replay draws the same numbers.
//!
//! ```
//! use rig_contract::scenario::Scenario;
//! let err = Scenario::from_toml("schema_version = 1\nname = 'x'\nbogus = 1\n", "x.toml").unwrap_err();
//! assert!(err.to_string().starts_with("x.toml:"));
//! ```

// `#[derive(Fields)]` names its trait by the crate's name, here as in any crate that uses it.
extern crate self as rig_contract;

pub mod angle;
pub mod catalogue;
pub mod edit;
pub mod endpoint;
pub mod fields;
pub mod files;
pub mod graph;
pub mod msg;
pub mod rng;
pub mod run_end;
pub mod scenario;
pub mod time;

pub use catalogue::{Message, sink, topic};
pub use msg::*;
pub use sink::MessageSink;
