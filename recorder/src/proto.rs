//! The log's protobuf encoding of rig messages, from each message's field list: one definition
//! (the `#[repr(C)]` struct in `rig_contract::msg`, with `#[derive(Fields)]`) gives the bytes, the
//! schema and the decoder, so no `.proto` file can drift from the layout
//! (docs/decisions/0021-log-encoding.md, 0033-protobuf-codec-generated-per-type.md).
//!
//! - The shape of a message is its [`Fields::SCHEMA`], listed at compile time: fields in
//!   declaration order, numbered from 1; a fixed array `[T; N]` is a packed `repeated` field, a
//!   nested struct a nested message, `RunEvent`'s text a `string`.
//! - [`descriptor_set`] turns it into the channel's schema: a `FileDescriptorSet` (proto3,
//!   package `rig`) naming the message `rig.<Type>`, what Foxglove, Lichtblick and the Python
//!   `mcap-protobuf-support` reader decode by.
//! - [`encode`] writes every field, zeros included, so a float reads back bit for bit (`-0.0`
//!   too). No field is a time Foxglove would read as one: the absolute time of a sample is its
//!   MCAP log time; sim time is `header.sim_time_ns`.
//! - [`decode`] reads any valid protobuf of the type (fields in any order, packed or not,
//!   unknown fields skipped) and fails with a message, never a panic, on damaged bytes: every
//!   length is checked against the bytes there are, and recursion follows the type, not the data.
//! - [`Floats::Single`] (`[log] floats = "f32"`, decision 0026): the same, with every `f64`
//!   field a protobuf `float` (the nearest `f32`), in the schema, the bytes and the decoder. The
//!   width is a const parameter of the encoder and the decoder, so the default path has no branch
//!   for it.

use std::fmt;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use rig_contract::fields::{FieldReader, FieldWriter, Fields, Kind, Scalar, Schema};

/// The package of every rig message's protobuf schema.
pub const PACKAGE: &str = "rig";

/// How `f64` fields go on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Floats {
    /// `double`, bit for bit.
    #[default]
    Double,
    /// `float`: rounded to the nearest `f32` (an `f64` past its range becomes an infinity).
    Single,
}

impl From<rig_contract::scenario::LogFloats> for Floats {
    fn from(f: rig_contract::scenario::LogFloats) -> Self {
        match f {
            rig_contract::scenario::LogFloats::F64 => Floats::Double,
            rig_contract::scenario::LogFloats::F32 => Floats::Single,
        }
    }
}

/// Why a message could not be decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProtoError(pub String);

impl fmt::Display for ProtoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ProtoError {}

// ---------------------------------------------------------------------------------------------
// Schemas

/// The channel schema of a message type: a binary `FileDescriptorSet` with one proto3 file.
pub fn descriptor_set<T: Fields>() -> Vec<u8> {
    descriptor_set_with::<T>(Floats::Double)
}

/// [`descriptor_set`], with `f64` fields declared as `floats` writes them.
pub fn descriptor_set_with<T: Fields>(floats: Floats) -> Vec<u8> {
    let message_type = messages(&T::SCHEMA).into_iter().map(|m| descriptor(m, floats)).collect();
    let file = FileDescriptorProto {
        name: Some(format!("{PACKAGE}/{}.proto", T::SCHEMA.name)),
        package: Some(PACKAGE.into()),
        message_type,
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

/// Every message type `schema` uses, itself first, each once.
fn messages(schema: &Schema) -> Vec<&Schema> {
    let mut out = vec![schema];
    let mut i = 0;
    while i < out.len() {
        for f in out[i].fields {
            if let Kind::Message(m) = f.kind
                && !out.iter().any(|s| s.name == m.name)
            {
                out.push(m);
            }
        }
        i += 1;
    }
    out
}

fn descriptor(schema: &Schema, floats: Floats) -> DescriptorProto {
    let field = schema
        .fields
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let (ty, type_name) = match f.kind {
                Kind::Scalar(Scalar::F64) if floats == Floats::Single => (Type::Float, None),
                Kind::Scalar(s) => (scalar_type(s), None),
                Kind::Message(m) => (Type::Message, Some(format!(".{PACKAGE}.{}", m.name))),
            };
            FieldDescriptorProto {
                name: Some(f.name.into()),
                number: Some(i as i32 + 1),
                label: Some(if f.array.is_some() { Label::Repeated } else { Label::Optional } as i32),
                r#type: Some(ty as i32),
                type_name,
                json_name: Some(f.name.into()),
                ..Default::default()
            }
        })
        .collect();
    DescriptorProto { name: Some(schema.name.into()), field, ..Default::default() }
}

fn scalar_type(s: Scalar) -> Type {
    match s {
        Scalar::F64 => Type::Double,
        Scalar::U64 => Type::Uint64,
        Scalar::U32 => Type::Uint32,
        Scalar::I64 => Type::Int64,
        Scalar::Str => Type::String,
    }
}

// ---------------------------------------------------------------------------------------------
// Encoding

const VARINT: u8 = 0;
const I64: u8 = 1;
const LEN: u8 = 2;
const I32: u8 = 5;

#[inline]
fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn varint_len(v: u64) -> usize {
    // 7 bits a byte; 0 takes one.
    (64 - (v | 1).leading_zeros() as usize).div_ceil(7)
}

#[inline]
fn put_key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(buf, (u64::from(field) << 3) | u64::from(wire));
}

/// Appends `msg`'s protobuf to `buf`.
pub fn encode<T: Fields>(msg: &T, buf: &mut Vec<u8>) {
    encode_with(msg, buf, Floats::Double)
}

/// [`encode`], with `f64` fields written as `floats` says.
pub fn encode_with<T: Fields>(msg: &T, buf: &mut Vec<u8>, floats: Floats) {
    match floats {
        Floats::Double => msg.write_fields(&mut Writer::<false> { buf }),
        Floats::Single => msg.write_fields(&mut Writer::<true> { buf }),
    }
}

/// Writes a message's fields (the top-level message has no key or length). `SINGLE`: `f64` as
/// `float` ([`Floats::Single`]), here and in the messages it nests.
struct Writer<'a, const SINGLE: bool> {
    buf: &'a mut Vec<u8>,
}

impl<const SINGLE: bool> Writer<'_, SINGLE> {
    fn packed_varints(&mut self, number: u32, v: impl Iterator<Item = u64> + Clone) {
        put_key(self.buf, number, LEN);
        put_varint(self.buf, v.clone().map(varint_len).sum::<usize>() as u64);
        v.for_each(|x| put_varint(self.buf, x));
    }
}

impl<const SINGLE: bool> FieldWriter for Writer<'_, SINGLE> {
    #[inline]
    fn u64(&mut self, number: u32, v: u64) {
        put_key(self.buf, number, VARINT);
        put_varint(self.buf, v);
    }
    #[inline]
    fn u32(&mut self, number: u32, v: u32) {
        self.u64(number, u64::from(v));
    }
    #[inline]
    fn i64(&mut self, number: u32, v: i64) {
        // Two's complement: a negative int64 is a 10-byte varint.
        self.u64(number, v as u64);
    }
    #[inline]
    fn f64(&mut self, number: u32, v: f64) {
        if SINGLE {
            put_key(self.buf, number, I32);
            self.buf.extend_from_slice(&(v as f32).to_le_bytes());
        } else {
            put_key(self.buf, number, I64);
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
    }
    fn str(&mut self, number: u32, v: &str) {
        put_key(self.buf, number, LEN);
        put_varint(self.buf, v.len() as u64);
        self.buf.extend_from_slice(v.as_bytes());
    }
    fn u64s(&mut self, number: u32, v: &[u64]) {
        if !v.is_empty() {
            self.packed_varints(number, v.iter().copied());
        }
    }
    fn u32s(&mut self, number: u32, v: &[u32]) {
        if !v.is_empty() {
            self.packed_varints(number, v.iter().map(|x| u64::from(*x)));
        }
    }
    #[inline]
    fn f64s(&mut self, number: u32, v: &[f64]) {
        if v.is_empty() {
            return;
        }
        put_key(self.buf, number, LEN);
        put_varint(self.buf, (v.len() * if SINGLE { 4 } else { 8 }) as u64);
        for x in v {
            if SINGLE {
                self.buf.extend_from_slice(&(*x as f32).to_le_bytes());
            } else {
                self.buf.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
    #[inline]
    fn message<T: Fields>(&mut self, number: u32, v: &T) {
        put_key(self.buf, number, LEN);
        // One byte for the length, widened once the length is known (rig's nested messages fit).
        let start = self.buf.len();
        self.buf.push(0);
        v.write_fields(&mut Writer::<SINGLE> { buf: self.buf });
        let len = self.buf.len() - start - 1;
        if len < 0x80 {
            self.buf[start] = len as u8;
        } else {
            let mut prefix = Vec::with_capacity(3);
            put_varint(&mut prefix, len as u64);
            self.buf.splice(start..start + 1, prefix);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding

/// Decodes `bytes` as a `T` (see the module docs for what it accepts).
pub fn decode<T: Fields>(bytes: &[u8]) -> Result<T, ProtoError> {
    decode_with(bytes, Floats::Double)
}

/// [`decode`] of bytes whose `f64` fields were written as `floats` says (a `float` reads back
/// widened, exactly).
pub fn decode_with<T: Fields>(bytes: &[u8], floats: Floats) -> Result<T, ProtoError> {
    match floats {
        Floats::Double => Reader::<false>::new::<T>(bytes)?.read(),
        Floats::Single => Reader::<true>::new::<T>(bytes)?.read(),
    }
}

/// One occurrence of a field on the wire.
#[derive(Debug, Clone, Copy)]
enum Wire<'de> {
    Varint(u64),
    I64(u64),
    I32(u32),
    Len(&'de [u8]),
}

fn damaged<T>(what: &str) -> Result<T, ProtoError> {
    Err(ProtoError(format!("damaged protobuf: {what}")))
}

fn read_varint(bytes: &mut &[u8]) -> Result<u64, ProtoError> {
    let mut v = 0u64;
    for i in 0..10 {
        let Some((&b, rest)) = bytes.split_first() else { return damaged("a varint runs past the end") };
        *bytes = rest;
        v |= u64::from(b & 0x7f) << (7 * i);
        if b < 0x80 {
            return Ok(v);
        }
    }
    damaged("a varint longer than 10 bytes")
}

fn take<'de>(bytes: &mut &'de [u8], n: usize) -> Result<&'de [u8], ProtoError> {
    if bytes.len() < n {
        return damaged(&format!("a field of {n} bytes with {} left", bytes.len()));
    }
    let (head, rest) = bytes.split_at(n);
    *bytes = rest;
    Ok(head)
}

fn to<T: TryFrom<u64>>(v: u64, what: &str) -> Result<T, ProtoError> {
    T::try_from(v).map_err(|_| ProtoError(format!("{v} does not fit a {what}")))
}

/// Gives a message's fields from their occurrences in wire order, as (field number, value);
/// numbers beyond the type's are skipped. One allocation per message, whatever its field count.
/// `SINGLE`: the `f64` fields are `float`s on the wire ([`Floats::Single`]).
///
/// A field that is not there reads as zero until the message is read, and then is the error: a
/// damaged field is named first, wherever it is.
struct Reader<'de, const SINGLE: bool> {
    occurrences: Vec<(u32, Wire<'de>)>,
    missing: Option<&'static str>,
}

impl<'de, const SINGLE: bool> Reader<'de, SINGLE> {
    fn new<T: Fields>(mut bytes: &'de [u8]) -> Result<Self, ProtoError> {
        let n_fields = T::SCHEMA.fields.len() as u64;
        let mut occurrences = Vec::with_capacity(T::SCHEMA.fields.len() + 2);
        while !bytes.is_empty() {
            let key = read_varint(&mut bytes)?;
            let number = key >> 3;
            let wire = match key & 7 {
                0 => Wire::Varint(read_varint(&mut bytes)?),
                1 => Wire::I64(u64::from_le_bytes(take(&mut bytes, 8)?.try_into().expect("8 bytes"))),
                2 => {
                    let len = read_varint(&mut bytes)?;
                    let len = usize::try_from(len).map_err(|_| ProtoError("damaged protobuf: a huge length".into()))?;
                    Wire::Len(take(&mut bytes, len)?)
                }
                5 => Wire::I32(u32::from_le_bytes(take(&mut bytes, 4)?.try_into().expect("4 bytes"))),
                w => return damaged(&format!("wire type {w} (groups or garbage)")),
            };
            if number == 0 {
                return damaged("field number 0");
            }
            if number <= n_fields {
                occurrences.push((number as u32, wire));
            }
        }
        Ok(Self { occurrences, missing: None })
    }

    /// The message, or why not.
    fn read<T: Fields>(mut self) -> Result<T, ProtoError> {
        let m = T::read_fields(&mut self)?;
        match self.missing {
            None => Ok(m),
            Some(name) => Err(ProtoError(format!("missing field `{name}`"))),
        }
    }

    /// The field's last occurrence (the one that counts for a scalar, as protobuf says); `None`
    /// when it has none (noted as missing).
    fn last(&mut self, number: u32, name: &'static str) -> Option<Wire<'de>> {
        match self.occurrences.iter().rev().find(|(n, _)| *n == number) {
            Some((_, w)) => Some(*w),
            None => {
                self.missing.get_or_insert(name);
                None
            }
        }
    }

    fn varint(&mut self, number: u32, name: &'static str) -> Result<u64, ProtoError> {
        match self.last(number, name) {
            None => Ok(0),
            Some(Wire::Varint(v)) => Ok(v),
            Some(w) => in_field(name, damaged(&format!("expected a varint, found {w:?}"))),
        }
    }

    /// The `N` elements of a repeated field, each read by `element` from a packed run or from an
    /// occurrence of its own.
    fn elements<E: Copy + Default, const N: usize>(
        &mut self,
        number: u32,
        name: &'static str,
        mut element: impl FnMut(Element<'_, 'de>) -> Result<E, ProtoError>,
    ) -> Result<[E; N], ProtoError> {
        if self.last(number, name).is_none() {
            return Ok([E::default(); N]);
        }
        let mut of_field = self.occurrences.iter().filter(|(n, _)| *n == number).map(|(_, w)| *w);
        let mut packed: &'de [u8] = &[];
        let mut out = [E::default(); N];
        for (i, slot) in out.iter_mut().enumerate() {
            let mut one = None;
            while packed.is_empty() {
                match of_field.next() {
                    None => return in_field(name, damaged("fewer elements than the array holds")),
                    Some(Wire::Len(b)) => packed = b,
                    Some(w) => {
                        one = Some(w);
                        break;
                    }
                }
            }
            let e = match one {
                Some(w) => Element::Single(w),
                None => Element::Packed(&mut packed),
            };
            *slot = element(e).map_err(|e| ProtoError(format!("field `{name}`: {e}")))?;
            // A longer packed run is another layout (or doubles read as floats): not this array.
            if i + 1 == N && one.is_none() && !packed.is_empty() {
                return in_field(name, damaged("a packed array of more elements than its type's"));
            }
        }
        Ok(out)
    }
}

fn in_field<T>(name: &str, r: Result<T, ProtoError>) -> Result<T, ProtoError> {
    r.map_err(|e| ProtoError(format!("field `{name}`: {e}")))
}

/// Where one element of a repeated field is: in a packed run, or an occurrence of its own.
enum Element<'p, 'de> {
    Single(Wire<'de>),
    Packed(&'p mut &'de [u8]),
}

impl Element<'_, '_> {
    fn varint(self) -> Result<u64, ProtoError> {
        match self {
            Element::Packed(bytes) => read_varint(bytes),
            Element::Single(Wire::Varint(v)) => Ok(v),
            Element::Single(w) => damaged(&format!("expected a varint element, found {w:?}")),
        }
    }
    fn fixed<const N: usize>(self) -> Result<[u8; N], ProtoError> {
        match self {
            Element::Packed(bytes) => Ok(take(bytes, N)?.try_into().expect("N bytes")),
            Element::Single(Wire::I64(b)) if N == 8 => Ok(b.to_le_bytes()[..N].try_into().expect("N bytes")),
            Element::Single(Wire::I32(b)) if N == 4 => Ok(b.to_le_bytes()[..N].try_into().expect("N bytes")),
            Element::Single(w) => damaged(&format!("expected a {N}-byte element, found {w:?}")),
        }
    }
}

impl<'de, const SINGLE: bool> FieldReader for Reader<'de, SINGLE> {
    type Error = ProtoError;

    fn u64(&mut self, number: u32, name: &'static str) -> Result<u64, ProtoError> {
        self.varint(number, name)
    }
    fn u32(&mut self, number: u32, name: &'static str) -> Result<u32, ProtoError> {
        in_field(name, to(self.varint(number, name)?, "u32"))
    }
    fn i64(&mut self, number: u32, name: &'static str) -> Result<i64, ProtoError> {
        Ok(self.varint(number, name)? as i64)
    }
    fn f64(&mut self, number: u32, name: &'static str) -> Result<f64, ProtoError> {
        match self.last(number, name) {
            None => Ok(0.0),
            Some(Wire::I64(b)) if !SINGLE => Ok(f64::from_bits(b)),
            Some(Wire::I32(b)) if SINGLE => Ok(f64::from(f32::from_bits(b))),
            Some(w) => {
                let width = if SINGLE { "float" } else { "double" };
                in_field(name, damaged(&format!("expected a {width}, found {w:?}")))
            }
        }
    }
    fn str(&mut self, number: u32, name: &'static str) -> Result<&str, ProtoError> {
        match self.last(number, name) {
            None => Ok(""),
            Some(Wire::Len(b)) => match std::str::from_utf8(b) {
                Ok(s) => Ok(s),
                Err(_) => in_field(name, damaged("a string that is not UTF-8")),
            },
            Some(w) => in_field(name, damaged(&format!("expected a string, found {w:?}"))),
        }
    }
    fn u64s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[u64; N], ProtoError> {
        self.elements(number, name, |e| e.varint())
    }
    fn u32s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[u32; N], ProtoError> {
        self.elements(number, name, |e| to(e.varint()?, "u32"))
    }
    fn f64s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[f64; N], ProtoError> {
        if SINGLE {
            self.elements(number, name, |e| Ok(f64::from(f32::from_le_bytes(e.fixed::<4>()?))))
        } else {
            self.elements(number, name, |e| Ok(f64::from_le_bytes(e.fixed::<8>()?)))
        }
    }
    fn message<T: Fields>(&mut self, number: u32, name: &'static str) -> Result<T, ProtoError> {
        match self.last(number, name) {
            // A stand-in, never returned: this message is missing a field.
            None => T::read_fields(&mut Reader::<SINGLE> { occurrences: Vec::new(), missing: None }),
            Some(Wire::Len(bytes)) => in_field(name, Reader::<SINGLE>::new::<T>(bytes).and_then(Reader::read)),
            Some(w) => in_field(name, damaged(&format!("expected a message, found {w:?}"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost_types::FileDescriptorSet;
    use rig_contract::catalogue::{Message, from_bytes};
    use rig_contract::msg::*;

    fn round_trip<T: Fields + PartialEq + std::fmt::Debug>(m: &T) -> T {
        let mut buf = Vec::new();
        encode(m, &mut buf);
        decode(&buf).unwrap()
    }

    /// Messages of type `T` with edge values in every field (every bit pattern is a valid
    /// message): zeros, `-0.0`, infinities, NaNs, subnormals, the largest integers, values near
    /// the varint length steps, and random words; the same ones every run.
    fn edge_messages<T: Message>(n: usize) -> Vec<T> {
        let mut state = 0x9e37_79b9_7f4a_7c15u64 ^ std::mem::size_of::<T>() as u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        (0..n)
            .map(|_| {
                let mut bytes = Vec::with_capacity(std::mem::size_of::<T>() + 8);
                while bytes.len() < std::mem::size_of::<T>() {
                    let r = next();
                    let word: u64 = match r % 12 {
                        0 | 1 => 0,
                        2 => (-0.0f64).to_bits(),
                        3 => f64::INFINITY.to_bits() | (r & (1 << 63)),
                        4 => f64::NAN.to_bits() | (next() & 0xf_ffff),
                        5 => next() & 0xf_ffff_ffff_ffff, // a subnormal
                        6 => u64::MAX,
                        7 => (1u64 << (next() % 64)) - 1 + (next() % 3),
                        8 => (next() % 300) | ((next() % 300) << 32),
                        9 => f64::from(next() as f32).to_bits(),
                        _ => next(),
                    };
                    bytes.extend_from_slice(&word.to_le_bytes());
                }
                bytes.truncate(std::mem::size_of::<T>());
                from_bytes::<T>(&bytes).expect("the type's size")
            })
            .collect()
    }

    #[test]
    fn floats_read_back_bit_for_bit() {
        let s = PlantState {
            header: Header { seq: u64::MAX, sim_time_ns: 7, mono_time_ns: 1 << 40 },
            position_m: [-0.0, f64::MIN_POSITIVE / 2.0, std::f64::consts::PI],
            euler_rad: [1e-300, -1e300, 5e-324],
            flags: u32::MAX,
            ..Default::default()
        };
        let back = round_trip(&s);
        assert_eq!(back.position_m.map(f64::to_bits), s.position_m.map(f64::to_bits));
        assert_eq!(back.euler_rad.map(f64::to_bits), s.euler_rad.map(f64::to_bits));
        assert_eq!(back, s);
        let t = LoopTiming { slack_ns: -123_456, ..Default::default() };
        assert_eq!(round_trip(&t), t);
        let e = RunEvent::new(Header::default(), Role::Plant, event_kind::WATCHDOG, 2, "held: ünïcode");
        assert_eq!(round_trip(&e), e);
    }

    #[test]
    fn single_floats_are_the_nearest_f32_in_nested_messages_and_arrays_and_say_so_in_the_schema() {
        let third = 1.0 / 3.0;
        let s = PlantState {
            header: Header { seq: 9, sim_time_ns: 7, mono_time_ns: 1 << 40 },
            position_m: [third, -0.0, 1e300],
            rotor_rpm: [6000.123456789; 4],
            step: u64::MAX,
            ..Default::default()
        };
        let (mut single, mut double) = (Vec::new(), Vec::new());
        encode_with(&s, &mut single, Floats::Single);
        encode(&s, &mut double);
        assert!(single.len() < double.len() * 2 / 3, "{} against {} bytes", single.len(), double.len());
        let back: PlantState = decode_with(&single, Floats::Single).unwrap();
        let f32_of = |x: f64| f64::from(x as f32);
        assert_eq!(back.position_m.map(f64::to_bits), [f32_of(third), -0.0, f64::INFINITY].map(f64::to_bits));
        assert_eq!(back.rotor_rpm, [f32_of(6000.123456789); 4]);
        assert_eq!((back.header, back.step), (s.header, s.step), "integers untouched");
        // Nested messages' floats too (the attitude loop's per-axis internals).
        let i = AttitudeInternals {
            pitch: AxisInternals { e: third, s: -2.5e-7, ..Default::default() },
            thrust_n: 14.715,
            ..Default::default()
        };
        let mut buf = Vec::new();
        encode_with(&i, &mut buf, Floats::Single);
        let back: AttitudeInternals = decode_with(&buf, Floats::Single).unwrap();
        assert_eq!((back.pitch.e, back.pitch.s, back.thrust_n), (f32_of(third), f32_of(-2.5e-7), f32_of(14.715)));
        // Read with the wrong width: an error naming the field, never a wrong value or a panic.
        let e = decode::<PlantState>(&single).unwrap_err().to_string();
        assert!(e.contains("position_m") || e.contains("rotor_rpm") || e.contains("euler_rad"), "{e}");
        assert!(decode_with::<PlantState>(&double, Floats::Single).is_err());
        // The schema declares `float` for every f64, nested ones included, and leaves the rest.
        let set =
            FileDescriptorSet::decode(descriptor_set_with::<AttitudeInternals>(Floats::Single).as_slice()).unwrap();
        let ty = |m: &str, f: &str| {
            let m = set.file[0].message_type.iter().find(|d| d.name() == m).unwrap();
            m.field.iter().find(|d| d.name() == f).unwrap().r#type()
        };
        assert_eq!((ty("AxisInternals", "e"), ty("AttitudeInternals", "thrust_n")), (Type::Float, Type::Float));
        assert_eq!(ty("AttitudeInternals", "source_state_seq"), Type::Uint64);
    }

    #[test]
    fn the_schema_names_every_field_and_nested_message() {
        let set = FileDescriptorSet::decode(descriptor_set::<PlantState>().as_slice()).unwrap();
        let file = &set.file[0];
        assert_eq!(file.package(), "rig");
        let names: Vec<&str> = file.message_type.iter().map(|m| m.name()).collect();
        assert_eq!(names, ["PlantState", "Header"]);
        let state = &file.message_type[0];
        let position = state.field.iter().find(|f| f.name() == "position_m").unwrap();
        assert_eq!((position.label(), position.r#type()), (Label::Repeated, Type::Double));
        let header = state.field.iter().find(|f| f.name() == "header").unwrap();
        assert_eq!((header.r#type(), header.type_name()), (Type::Message, ".rig.Header"));
        let set = FileDescriptorSet::decode(descriptor_set::<RunEvent>().as_slice()).unwrap();
        let fields: Vec<(&str, Type)> =
            set.file[0].message_type[0].field.iter().map(|f| (f.name(), f.r#type())).collect();
        assert_eq!(fields[4], ("text", Type::String), "{fields:?}");
        assert_eq!(fields.len(), 5, "no text_len on the wire: {fields:?}");
    }

    #[test]
    fn damaged_bytes_are_errors_not_panics() {
        let s = PlantState { position_m: [1.0, 2.0, 3.0], ..Default::default() };
        let mut buf = Vec::new();
        encode(&s, &mut buf);
        // Every truncation and every single-byte corruption: an error or a value, never a panic.
        for n in 0..buf.len() {
            let _ = decode::<PlantState>(&buf[..n]);
            for flip in [0x00u8, 0xff, 0x80, 0x07] {
                let mut b = buf.clone();
                b[n] = flip;
                let _ = decode::<PlantState>(&b);
            }
        }
        assert!(decode::<PlantState>(&buf[..buf.len() - 3]).is_err());
        let huge = [0x0a, 0xff, 0xff, 0xff, 0xff, 0x0f];
        assert!(decode::<PlantState>(&huge).unwrap_err().0.contains("damaged"));
        // A field that is not there is named.
        let e = decode::<StepAck>(&[]).unwrap_err().0;
        assert_eq!(e, "missing field `header`");
    }

    #[test]
    fn unpacked_and_reordered_fields_decode_as_protobuf_allows() {
        // RotorCommand written by prost-style code: rotor_rpm unpacked, fields reversed.
        let rpm_field = RotorCommand::SCHEMA.fields.iter().position(|f| f.name == "rotor_rpm").unwrap() as u32 + 1;
        let mut buf = Vec::new();
        for x in [1.0f64, 2.0, 3.0, 4.0] {
            put_key(&mut buf, rpm_field, I64);
            buf.extend_from_slice(&x.to_le_bytes());
        }
        let mut full = Vec::new();
        encode(&RotorCommand::default(), &mut full);
        buf.extend_from_slice(&full); // later packed occurrence of rotor_rpm adds 4 more zeros: ignored
        let back: RotorCommand = decode(&buf).unwrap();
        assert_eq!(back.rotor_rpm, [1.0, 2.0, 3.0, 4.0]);
    }

    /// The log's bytes as the serde-traced codec (before decision 0033) wrote them, which every
    /// reader of older logs depends on: two messages spelled out, and a CRC-32 of the schema and
    /// 50 edge-valued messages of every type in both float widths.
    #[test]
    fn the_bytes_are_the_logs_bytes() {
        let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
        let s = StepAck { header: Header { seq: 300, sim_time_ns: 1_000_000, mono_time_ns: 0 }, state_seq: u64::MAX };
        let mut b = Vec::new();
        encode(&s, &mut b);
        assert_eq!(hex(&b), "0a0908ac0210c0843d180010ffffffffffffffffff01");
        let r = RotorCommand {
            header: Header { seq: 1, sim_time_ns: 2, mono_time_ns: 3 },
            rotor_rpm: [6000.5, -0.0, 1.0 / 3.0, 1e300],
            saturated_mask: 9,
            ..Default::default()
        };
        let (mut double, mut single) = (Vec::new(), Vec::new());
        encode(&r, &mut double);
        encode_with(&r, &mut single, Floats::Single);
        assert_eq!(
            hex(&double),
            concat!(
                "0a060801100218031000180020002800322000000000000000000000000000000000000000000000000000000000000000003a20000000000000000000000000000000000000",
                "00000000000000000000000000004220000000008070b7400000000000000080555555555555d53f9c7500883ce4377e48095000"
            )
        );
        assert_eq!(
            hex(&single),
            "0a0608011002180310001800200028003210000000000000000000000000000000003a100000000000000000000000000000000042100084bb4500000080abaaaa3e0000807f48095000"
        );

        fn corpus<T: Message>(floats: Floats) -> (String, (u32, usize)) {
            let mut all = descriptor_set_with::<T>(floats);
            for m in edge_messages::<T>(50) {
                encode_with(&m, &mut all, floats);
            }
            (T::TYPE_NAME.to_string(), (crc32fast::hash(&all), all.len()))
        }
        let mut got = Vec::new();
        macro_rules! both {
            ($t:ty) => {
                let (name, double) = corpus::<$t>(Floats::Double);
                got.push((name, [double, corpus::<$t>(Floats::Single).1]));
            };
        }
        both!(PlantState);
        both!(Actuation);
        both!(RotorCommand);
        both!(AttitudeInternals);
        both!(AttitudeSetpoint);
        both!(PositionInternals);
        both!(Reference);
        both!(ImuSample);
        both!(PositionFix);
        both!(LoopTiming);
        both!(MachineStats);
        both!(RunEvent);
        both!(RunControl);
        both!(Ready);
        both!(StepAck);
        both!(LoopRelease);
        both!(ClockOffset);
        // (type, [(CRC-32, bytes) with doubles, with floats])
        let want: &[(&str, [(u32, usize); 2])] = &[
            ("rig::PlantState", [(0xdc961ce2, 12188), (0x4afe970e, 8188)]),
            ("rig::Actuation", [(0x46b44210, 3369), (0x46b44210, 3369)]),
            ("rig::RotorCommand", [(0xbb811609, 9141), (0xfd5b5324, 6741)]),
            ("rig::AttitudeInternals", [(0x73f89e7e, 10292), (0x8a62871a, 6892)]),
            ("rig::AttitudeSetpoint", [(0x6c06c216, 5716), (0x05aded3f, 4316)]),
            ("rig::PositionInternals", [(0x87475327, 9332), (0x1aa0d75c, 6332)]),
            ("rig::Reference", [(0xc4e24136, 5549), (0x4d465869, 3749)]),
            ("rig::ImuSample", [(0xbf5692fb, 5158), (0x213504d3, 3958)]),
            ("rig::PositionFix", [(0xaf25cb97, 4250), (0x58773078, 3450)]),
            ("rig::LoopTiming", [(0xe1537980, 9502), (0xe1537980, 9502)]),
            ("rig::MachineStats", [(0x0eea7075, 4338), (0x1afaf638, 3938)]),
            // Re-pinned when an event's text room grew from 200 to 480 bytes: the edge-valued
            // events carry longer texts; a text's bytes in the log are unchanged.
            ("rig::RunEvent", [(0xa7d4b23d, 3051), (0xa7d4b23d, 3051)]),
            ("rig::RunControl", [(0x085acf7f, 2825), (0x085acf7f, 2825)]),
            ("rig::Ready", [(0xba4e6b7a, 2412), (0xba4e6b7a, 2412)]),
            ("rig::StepAck", [(0x23e55f74, 1892), (0x23e55f74, 1892)]),
            ("rig::LoopRelease", [(0xcf00025e, 4612), (0xcf00025e, 4612)]),
            ("rig::ClockOffset", [(0x374387b6, 2761), (0x374387b6, 2761)]),
        ];
        let got: Vec<(&str, [(u32, usize); 2])> = got.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        assert_eq!(got, want);
    }

    #[test]
    fn varint_lengths_are_protobufs() {
        for v in [0u64, 1, 127, 128, 16_383, 16_384, u64::MAX >> 1, u64::MAX] {
            let mut b = Vec::new();
            put_varint(&mut b, v);
            assert_eq!(varint_len(v), b.len(), "{v}");
        }
    }
}
