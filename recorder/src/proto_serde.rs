//! The log's protobuf encoding of rig messages, driven by their serde derives: one definition (the
//! `#[repr(C)]` struct in `rig_contract::msg`) gives the bytes, the schema and the decoder, so no
//! `.proto` file can drift from the layout (docs/decisions/0021-log-encoding.md).
//!
//! - [`Shape::of`] traces a message type from its `Default` value: fields in declaration order,
//!   numbered from 1; a fixed array `[T; N]` is a `repeated` field (packed for numbers), a nested
//!   struct a nested message, `&str` a `string`.
//! - [`descriptor_set`] turns a shape into the channel's schema: a `FileDescriptorSet` (proto3,
//!   package `rig`) naming the message `rig.<Type>`, what Foxglove, Lichtblick and the Python
//!   `mcap-protobuf-support` reader decode by.
//! - [`encode`] writes every field, zeros included, so a float reads back bit for bit (`-0.0`
//!   too). No field is a time Foxglove would read as one: the absolute time of a sample is its
//!   MCAP log time; sim time is `header.sim_time_ns`.
//! - [`decode`] reads any valid protobuf of the type (fields in any order, packed or not,
//!   unknown fields skipped) and fails with a message, never a panic, on damaged bytes: every
//!   length is checked against the bytes there are, and recursion follows the type, not the data.
//! - [`Floats::Single`] (`[log] floats = "f32"`, decision 0026): the same, with every `f64`
//!   field a protobuf `float` (the nearest `f32`), in the schema, the bytes and the decoder.

use std::fmt;

use prost::Message as _;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};
use serde::de::{self, DeserializeOwned, IntoDeserializer, MapAccess, SeqAccess, Visitor};
use serde::ser::{self, Impossible, Serialize};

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

/// Why a message could not be encoded, traced or decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProtoError(pub String);

impl fmt::Display for ProtoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ProtoError {}

impl ser::Error for ProtoError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        ProtoError(msg.to_string())
    }
}

impl de::Error for ProtoError {
    fn custom<T: fmt::Display>(msg: T) -> Self {
        ProtoError(msg.to_string())
    }
}

// ---------------------------------------------------------------------------------------------
// Shapes

/// The scalar kinds rig messages use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    F64,
    F32,
    U64,
    U32,
    I64,
    I32,
    Bool,
    Str,
}

/// What one field holds.
#[derive(Debug, Clone, PartialEq)]
pub enum Kind {
    Scalar(Scalar),
    Message(Shape),
}

/// One field: its name, what it holds, and its length when it is a fixed array.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    pub name: String,
    pub kind: Kind,
    pub array: Option<usize>,
}

/// A message type's fields, in wire order (field number = index + 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Shape {
    pub name: String,
    pub fields: Vec<Field>,
}

impl Shape {
    /// The shape of `T`, traced from its default value.
    pub fn of<T: Serialize + Default>() -> Result<Shape, ProtoError> {
        Self::of_value(&T::default())
    }

    /// The shape of `sample`'s type (rig messages have one shape whatever their values).
    pub fn of_value<T: Serialize>(sample: &T) -> Result<Shape, ProtoError> {
        match sample.serialize(KindTracer)? {
            (Kind::Message(shape), None) => Ok(shape),
            _ => Err(ProtoError("only structs are messages".into())),
        }
    }

    /// Every message type this one uses, itself first, each once.
    fn messages(&self) -> Vec<&Shape> {
        let mut out = vec![self];
        let mut i = 0;
        while i < out.len() {
            for f in &out[i].fields {
                if let Kind::Message(m) = &f.kind
                    && !out.iter().any(|s| s.name == m.name)
                {
                    out.push(m);
                }
            }
            i += 1;
        }
        out
    }
}

/// Serializes a value into its kind (and array length) instead of bytes.
struct KindTracer;

type Traced = (Kind, Option<usize>);

fn scalar(s: Scalar) -> Result<Traced, ProtoError> {
    Ok((Kind::Scalar(s), None))
}

fn unsupported<T>(what: &str) -> Result<T, ProtoError> {
    Err(ProtoError(format!("rig messages carry no {what}")))
}

impl ser::Serializer for KindTracer {
    type Ok = Traced;
    type Error = ProtoError;
    type SerializeSeq = Impossible<Traced, ProtoError>;
    type SerializeTuple = TupleTracer;
    type SerializeTupleStruct = Impossible<Traced, ProtoError>;
    type SerializeTupleVariant = Impossible<Traced, ProtoError>;
    type SerializeMap = Impossible<Traced, ProtoError>;
    type SerializeStruct = StructTracer;
    type SerializeStructVariant = Impossible<Traced, ProtoError>;

    fn serialize_bool(self, _: bool) -> Result<Traced, ProtoError> {
        scalar(Scalar::Bool)
    }
    fn serialize_i8(self, _: i8) -> Result<Traced, ProtoError> {
        scalar(Scalar::I32)
    }
    fn serialize_i16(self, _: i16) -> Result<Traced, ProtoError> {
        scalar(Scalar::I32)
    }
    fn serialize_i32(self, _: i32) -> Result<Traced, ProtoError> {
        scalar(Scalar::I32)
    }
    fn serialize_i64(self, _: i64) -> Result<Traced, ProtoError> {
        scalar(Scalar::I64)
    }
    fn serialize_u8(self, _: u8) -> Result<Traced, ProtoError> {
        scalar(Scalar::U32)
    }
    fn serialize_u16(self, _: u16) -> Result<Traced, ProtoError> {
        scalar(Scalar::U32)
    }
    fn serialize_u32(self, _: u32) -> Result<Traced, ProtoError> {
        scalar(Scalar::U32)
    }
    fn serialize_u64(self, _: u64) -> Result<Traced, ProtoError> {
        scalar(Scalar::U64)
    }
    fn serialize_f32(self, _: f32) -> Result<Traced, ProtoError> {
        scalar(Scalar::F32)
    }
    fn serialize_f64(self, _: f64) -> Result<Traced, ProtoError> {
        scalar(Scalar::F64)
    }
    fn serialize_char(self, _: char) -> Result<Traced, ProtoError> {
        unsupported("chars")
    }
    fn serialize_str(self, _: &str) -> Result<Traced, ProtoError> {
        scalar(Scalar::Str)
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<Traced, ProtoError> {
        unsupported("byte slices")
    }
    fn serialize_none(self) -> Result<Traced, ProtoError> {
        unsupported("options")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<Traced, ProtoError> {
        unsupported("options")
    }
    fn serialize_unit(self) -> Result<Traced, ProtoError> {
        unsupported("units")
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<Traced, ProtoError> {
        unsupported("unit structs")
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<Traced, ProtoError> {
        unsupported("enums")
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, v: &T) -> Result<Traced, ProtoError> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<Traced, ProtoError> {
        unsupported("enums")
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, ProtoError> {
        unsupported("variable-length sequences")
    }
    fn serialize_tuple(self, len: usize) -> Result<TupleTracer, ProtoError> {
        Ok(TupleTracer { len, kind: None })
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, ProtoError> {
        unsupported("tuple structs")
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, ProtoError> {
        unsupported("enums")
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, ProtoError> {
        unsupported("maps")
    }
    fn serialize_struct(self, name: &'static str, _: usize) -> Result<StructTracer, ProtoError> {
        Ok(StructTracer { shape: Shape { name: name.into(), fields: vec![] } })
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, ProtoError> {
        unsupported("enums")
    }
}

struct TupleTracer {
    len: usize,
    kind: Option<Kind>,
}

impl ser::SerializeTuple for TupleTracer {
    type Ok = Traced;
    type Error = ProtoError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), ProtoError> {
        let (kind, array) = v.serialize(KindTracer)?;
        if array.is_some() {
            return unsupported("arrays of arrays");
        }
        match &self.kind {
            Some(k) if *k != kind => unsupported("arrays of mixed elements"),
            _ => {
                self.kind = Some(kind);
                Ok(())
            }
        }
    }
    fn end(self) -> Result<Traced, ProtoError> {
        match self.kind {
            Some(k) => Ok((k, Some(self.len))),
            None => unsupported("empty arrays"),
        }
    }
}

struct StructTracer {
    shape: Shape,
}

impl ser::SerializeStruct for StructTracer {
    type Ok = Traced;
    type Error = ProtoError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, key: &'static str, v: &T) -> Result<(), ProtoError> {
        let (kind, array) = v.serialize(KindTracer)?;
        self.shape.fields.push(Field { name: key.into(), kind, array });
        Ok(())
    }
    fn end(self) -> Result<Traced, ProtoError> {
        Ok((Kind::Message(self.shape), None))
    }
}

// ---------------------------------------------------------------------------------------------
// Schemas

/// The channel schema of a message type: a binary `FileDescriptorSet` with one proto3 file.
pub fn descriptor_set(shape: &Shape) -> Vec<u8> {
    descriptor_set_with(shape, Floats::Double)
}

/// [`descriptor_set`], with `f64` fields declared as `floats` writes them.
pub fn descriptor_set_with(shape: &Shape, floats: Floats) -> Vec<u8> {
    let message_type = shape.messages().into_iter().map(|m| descriptor(m, floats)).collect();
    let file = FileDescriptorProto {
        name: Some(format!("{PACKAGE}/{}.proto", shape.name)),
        package: Some(PACKAGE.into()),
        message_type,
        syntax: Some("proto3".into()),
        ..Default::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

fn descriptor(shape: &Shape, floats: Floats) -> DescriptorProto {
    let field = shape
        .fields
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let (ty, type_name) = match &f.kind {
                Kind::Scalar(Scalar::F64) if floats == Floats::Single => (Type::Float, None),
                Kind::Scalar(s) => (scalar_type(*s), None),
                Kind::Message(m) => (Type::Message, Some(format!(".{PACKAGE}.{}", m.name))),
            };
            FieldDescriptorProto {
                name: Some(f.name.clone()),
                number: Some(i as i32 + 1),
                label: Some(if f.array.is_some() { Label::Repeated } else { Label::Optional } as i32),
                r#type: Some(ty as i32),
                type_name,
                json_name: Some(f.name.clone()),
                ..Default::default()
            }
        })
        .collect();
    DescriptorProto { name: Some(shape.name.clone()), field, ..Default::default() }
}

fn scalar_type(s: Scalar) -> Type {
    match s {
        Scalar::F64 => Type::Double,
        Scalar::F32 => Type::Float,
        Scalar::U64 => Type::Uint64,
        Scalar::U32 => Type::Uint32,
        Scalar::I64 => Type::Int64,
        Scalar::I32 => Type::Int32,
        Scalar::Bool => Type::Bool,
        Scalar::Str => Type::String,
    }
}

// ---------------------------------------------------------------------------------------------
// Encoding

const VARINT: u8 = 0;
const I64: u8 = 1;
const LEN: u8 = 2;
const I32: u8 = 5;

fn put_varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push((v as u8) | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

fn put_key(buf: &mut Vec<u8>, field: u32, wire: u8) {
    put_varint(buf, (u64::from(field) << 3) | u64::from(wire));
}

/// Writes the length of what was written since `start` in front of it.
fn close_len(buf: &mut Vec<u8>, start: usize) {
    let len = buf.len() - start;
    if len < 0x80 {
        buf.insert(start, len as u8);
    } else {
        let mut prefix = Vec::with_capacity(3);
        put_varint(&mut prefix, len as u64);
        buf.splice(start..start, prefix);
    }
}

/// Appends `msg`'s protobuf to `buf`.
pub fn encode<T: Serialize>(msg: &T, buf: &mut Vec<u8>) -> Result<(), ProtoError> {
    encode_with(msg, buf, Floats::Double)
}

/// [`encode`], with `f64` fields written as `floats` says.
pub fn encode_with<T: Serialize>(msg: &T, buf: &mut Vec<u8>, floats: Floats) -> Result<(), ProtoError> {
    match floats {
        Floats::Double => msg.serialize(MessageWriter::<false> { buf }),
        Floats::Single => msg.serialize(MessageWriter::<true> { buf }),
    }
}

/// Writes a struct's fields (the top-level message has no key or length). `SINGLE`: `f64` as
/// `float` ([`Floats::Single`]), here and in what it writes; a constant, so the default path
/// has no branch for it.
struct MessageWriter<'a, const SINGLE: bool> {
    buf: &'a mut Vec<u8>,
}

impl<'a, const SINGLE: bool> ser::Serializer for MessageWriter<'a, SINGLE> {
    type Ok = ();
    type Error = ProtoError;
    type SerializeSeq = Impossible<(), ProtoError>;
    type SerializeTuple = Impossible<(), ProtoError>;
    type SerializeTupleStruct = Impossible<(), ProtoError>;
    type SerializeTupleVariant = Impossible<(), ProtoError>;
    type SerializeMap = Impossible<(), ProtoError>;
    type SerializeStruct = FieldsWriter<'a, SINGLE>;
    type SerializeStructVariant = Impossible<(), ProtoError>;

    fn serialize_struct(self, _: &'static str, _: usize) -> Result<FieldsWriter<'a, SINGLE>, ProtoError> {
        Ok(FieldsWriter { buf: self.buf, next: 1, close_at: None })
    }

    fn serialize_bool(self, _: bool) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_i8(self, _: i8) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_i16(self, _: i16) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_i32(self, _: i32) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_i64(self, _: i64) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_u8(self, _: u8) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_u16(self, _: u16) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_u32(self, _: u32) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_u64(self, _: u64) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_f32(self, _: f32) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_f64(self, _: f64) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_char(self, _: char) -> Result<(), ProtoError> {
        unsupported("chars")
    }
    fn serialize_str(self, _: &str) -> Result<(), ProtoError> {
        unsupported("bare scalars")
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), ProtoError> {
        unsupported("byte slices")
    }
    fn serialize_none(self) -> Result<(), ProtoError> {
        unsupported("options")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), ProtoError> {
        unsupported("options")
    }
    fn serialize_unit(self) -> Result<(), ProtoError> {
        unsupported("units")
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), ProtoError> {
        unsupported("unit structs")
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), ProtoError> {
        unsupported("enums")
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, v: &T) -> Result<(), ProtoError> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), ProtoError> {
        unsupported("enums")
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, ProtoError> {
        unsupported("variable-length sequences")
    }
    fn serialize_tuple(self, _: usize) -> Result<Self::SerializeTuple, ProtoError> {
        unsupported("bare arrays")
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, ProtoError> {
        unsupported("tuple structs")
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, ProtoError> {
        unsupported("enums")
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, ProtoError> {
        unsupported("maps")
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, ProtoError> {
        unsupported("enums")
    }
}

struct FieldsWriter<'a, const SINGLE: bool> {
    buf: &'a mut Vec<u8>,
    next: u32,
    /// Where a nested message's fields start: its length goes there at the end.
    close_at: Option<usize>,
}

impl<const SINGLE: bool> ser::SerializeStruct for FieldsWriter<'_, SINGLE> {
    type Ok = ();
    type Error = ProtoError;
    fn serialize_field<T: ?Sized + Serialize>(&mut self, _: &'static str, v: &T) -> Result<(), ProtoError> {
        let field = self.next;
        self.next += 1;
        v.serialize(ValueWriter::<SINGLE> { buf: self.buf, field: Some(field) })
    }
    fn end(self) -> Result<(), ProtoError> {
        if let Some(start) = self.close_at {
            close_len(self.buf, start);
        }
        Ok(())
    }
}

/// Writes one value: a keyed field (`field: Some(n)`) or an element of a packed array (`None`).
struct ValueWriter<'a, const SINGLE: bool> {
    buf: &'a mut Vec<u8>,
    field: Option<u32>,
}

impl<const SINGLE: bool> ValueWriter<'_, SINGLE> {
    fn key(&mut self, wire: u8) {
        if let Some(f) = self.field {
            put_key(self.buf, f, wire);
        }
    }
    fn varint(mut self, v: u64) -> Result<(), ProtoError> {
        self.key(VARINT);
        put_varint(self.buf, v);
        Ok(())
    }
}

impl<'a, const SINGLE: bool> ser::Serializer for ValueWriter<'a, SINGLE> {
    type Ok = ();
    type Error = ProtoError;
    type SerializeSeq = Impossible<(), ProtoError>;
    type SerializeTuple = ArrayWriter<'a, SINGLE>;
    type SerializeTupleStruct = Impossible<(), ProtoError>;
    type SerializeTupleVariant = Impossible<(), ProtoError>;
    type SerializeMap = Impossible<(), ProtoError>;
    type SerializeStruct = FieldsWriter<'a, SINGLE>;
    type SerializeStructVariant = Impossible<(), ProtoError>;

    fn serialize_bool(self, v: bool) -> Result<(), ProtoError> {
        self.varint(u64::from(v))
    }
    fn serialize_i8(self, v: i8) -> Result<(), ProtoError> {
        self.serialize_i64(i64::from(v))
    }
    fn serialize_i16(self, v: i16) -> Result<(), ProtoError> {
        self.serialize_i64(i64::from(v))
    }
    fn serialize_i32(self, v: i32) -> Result<(), ProtoError> {
        // int32 is sign-extended to 64 bits on the wire.
        self.serialize_i64(i64::from(v))
    }
    fn serialize_i64(self, v: i64) -> Result<(), ProtoError> {
        self.varint(v as u64)
    }
    fn serialize_u8(self, v: u8) -> Result<(), ProtoError> {
        self.varint(u64::from(v))
    }
    fn serialize_u16(self, v: u16) -> Result<(), ProtoError> {
        self.varint(u64::from(v))
    }
    fn serialize_u32(self, v: u32) -> Result<(), ProtoError> {
        self.varint(u64::from(v))
    }
    fn serialize_u64(self, v: u64) -> Result<(), ProtoError> {
        self.varint(v)
    }
    fn serialize_f32(mut self, v: f32) -> Result<(), ProtoError> {
        self.key(I32);
        self.buf.extend_from_slice(&v.to_le_bytes());
        Ok(())
    }
    fn serialize_f64(mut self, v: f64) -> Result<(), ProtoError> {
        if SINGLE {
            self.key(I32);
            self.buf.extend_from_slice(&(v as f32).to_le_bytes());
        } else {
            self.key(I64);
            self.buf.extend_from_slice(&v.to_le_bytes());
        }
        Ok(())
    }
    fn serialize_char(self, _: char) -> Result<(), ProtoError> {
        unsupported("chars")
    }
    fn serialize_str(mut self, v: &str) -> Result<(), ProtoError> {
        if self.field.is_none() {
            return unsupported("arrays of strings");
        }
        self.key(LEN);
        put_varint(self.buf, v.len() as u64);
        self.buf.extend_from_slice(v.as_bytes());
        Ok(())
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), ProtoError> {
        unsupported("byte slices")
    }
    fn serialize_none(self) -> Result<(), ProtoError> {
        unsupported("options")
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), ProtoError> {
        unsupported("options")
    }
    fn serialize_unit(self) -> Result<(), ProtoError> {
        unsupported("units")
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), ProtoError> {
        unsupported("unit structs")
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), ProtoError> {
        unsupported("enums")
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, v: &T) -> Result<(), ProtoError> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), ProtoError> {
        unsupported("enums")
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, ProtoError> {
        unsupported("variable-length sequences")
    }
    fn serialize_tuple(self, _: usize) -> Result<ArrayWriter<'a, SINGLE>, ProtoError> {
        let Some(field) = self.field else { return unsupported("arrays of arrays") };
        Ok(ArrayWriter { buf: self.buf, field, packed_start: None })
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, ProtoError> {
        unsupported("tuple structs")
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, ProtoError> {
        unsupported("enums")
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, ProtoError> {
        unsupported("maps")
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<FieldsWriter<'a, SINGLE>, ProtoError> {
        // `ArrayWriter` never packs messages, so a nested one always has its field number.
        let Some(field) = self.field else { return unsupported("structs in packed arrays") };
        put_key(self.buf, field, LEN);
        let start = self.buf.len();
        Ok(FieldsWriter { buf: self.buf, next: 1, close_at: Some(start) })
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, ProtoError> {
        unsupported("enums")
    }
}

/// A fixed array: numbers packed into one length-delimited field, messages one field each.
struct ArrayWriter<'a, const SINGLE: bool> {
    buf: &'a mut Vec<u8>,
    field: u32,
    /// Where the packed numbers start, once the first one is written.
    packed_start: Option<usize>,
}

impl<const SINGLE: bool> ser::SerializeTuple for ArrayWriter<'_, SINGLE> {
    type Ok = ();
    type Error = ProtoError;
    fn serialize_element<T: ?Sized + Serialize>(&mut self, v: &T) -> Result<(), ProtoError> {
        if self.packed_start.is_none() && !is_message(v) {
            put_key(self.buf, self.field, LEN);
            self.packed_start = Some(self.buf.len());
        }
        match self.packed_start {
            Some(_) => v.serialize(ValueWriter::<SINGLE> { buf: self.buf, field: None }),
            None => v.serialize(ValueWriter::<SINGLE> { buf: self.buf, field: Some(self.field) }),
        }
    }
    fn end(self) -> Result<(), ProtoError> {
        if let Some(start) = self.packed_start {
            close_len(self.buf, start);
        }
        Ok(())
    }
}

/// Whether `v` serializes as a struct (cheap: the tracer stops at the first call).
fn is_message<T: ?Sized + Serialize>(v: &T) -> bool {
    matches!(v.serialize(KindProbe), Err(Probe::Struct))
}

/// Answers "is this a struct?" by failing at once with the answer.
struct KindProbe;

#[derive(Debug)]
enum Probe {
    Struct,
    Other,
}

impl fmt::Display for Probe {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{self:?}")
    }
}

impl std::error::Error for Probe {}

impl ser::Error for Probe {
    fn custom<T: fmt::Display>(_: T) -> Self {
        Probe::Other
    }
}

macro_rules! probe_other {
    ($($f:ident($t:ty)),*) => {
        $(fn $f(self, _: $t) -> Result<(), Probe> { Err(Probe::Other) })*
    };
}

impl ser::Serializer for KindProbe {
    type Ok = ();
    type Error = Probe;
    type SerializeSeq = Impossible<(), Probe>;
    type SerializeTuple = Impossible<(), Probe>;
    type SerializeTupleStruct = Impossible<(), Probe>;
    type SerializeTupleVariant = Impossible<(), Probe>;
    type SerializeMap = Impossible<(), Probe>;
    type SerializeStruct = Impossible<(), Probe>;
    type SerializeStructVariant = Impossible<(), Probe>;

    probe_other!(
        serialize_bool(bool),
        serialize_i8(i8),
        serialize_i16(i16),
        serialize_i32(i32),
        serialize_i64(i64),
        serialize_u8(u8),
        serialize_u16(u16),
        serialize_u32(u32),
        serialize_u64(u64),
        serialize_f32(f32),
        serialize_f64(f64),
        serialize_char(char),
        serialize_str(&str),
        serialize_bytes(&[u8]),
        serialize_unit_struct(&'static str)
    );
    fn serialize_none(self) -> Result<(), Probe> {
        Err(Probe::Other)
    }
    fn serialize_some<T: ?Sized + Serialize>(self, _: &T) -> Result<(), Probe> {
        Err(Probe::Other)
    }
    fn serialize_unit(self) -> Result<(), Probe> {
        Err(Probe::Other)
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), Probe> {
        Err(Probe::Other)
    }
    fn serialize_newtype_struct<T: ?Sized + Serialize>(self, _: &'static str, v: &T) -> Result<(), Probe> {
        v.serialize(self)
    }
    fn serialize_newtype_variant<T: ?Sized + Serialize>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: &T,
    ) -> Result<(), Probe> {
        Err(Probe::Other)
    }
    fn serialize_seq(self, _: Option<usize>) -> Result<Self::SerializeSeq, Probe> {
        Err(Probe::Other)
    }
    fn serialize_tuple(self, _: usize) -> Result<Self::SerializeTuple, Probe> {
        Err(Probe::Other)
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeTupleStruct, Probe> {
        Err(Probe::Other)
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeTupleVariant, Probe> {
        Err(Probe::Other)
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Probe> {
        Err(Probe::Other)
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Self::SerializeStruct, Probe> {
        Err(Probe::Struct)
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Self::SerializeStructVariant, Probe> {
        Err(Probe::Other)
    }
}

// ---------------------------------------------------------------------------------------------
// Decoding

/// Decodes `bytes` as a `T` (see the module docs for what it accepts).
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ProtoError> {
    decode_with(bytes, Floats::Double)
}

/// [`decode`] of bytes whose `f64` fields were written as `floats` says (a `float` reads back
/// widened, exactly).
pub fn decode_with<T: DeserializeOwned>(bytes: &[u8], floats: Floats) -> Result<T, ProtoError> {
    match floats {
        Floats::Double => T::deserialize(MessageReader::<false> { bytes }),
        Floats::Single => T::deserialize(MessageReader::<true> { bytes }),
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

/// A message's fields' occurrences in wire order, as (field index, value); fields beyond the
/// type's are skipped. One allocation per message, whatever its field count.
type Occurrences<'de> = Vec<(usize, Wire<'de>)>;

fn split_fields<'de>(mut bytes: &'de [u8], n_fields: usize) -> Result<Occurrences<'de>, ProtoError> {
    let mut fields = Vec::with_capacity(n_fields + 2);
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
        if let Some(i) = usize::try_from(number - 1).ok().filter(|i| *i < n_fields) {
            fields.push((i, wire));
        }
    }
    Ok(fields)
}

/// Deserializes a whole message.
/// `SINGLE`: the `f64` fields are `float`s on the wire ([`Floats::Single`]), here and in what it reads.
struct MessageReader<'de, const SINGLE: bool> {
    bytes: &'de [u8],
}

fn not_a_message<T>() -> Result<T, ProtoError> {
    Err(ProtoError("a protobuf message decodes only into a struct".into()))
}

impl<'de, const SINGLE: bool> de::Deserializer<'de> for MessageReader<'de, SINGLE> {
    type Error = ProtoError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, ProtoError> {
        not_a_message()
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        _: &'static str,
        fields: &'static [&'static str],
        visitor: V,
    ) -> Result<V::Value, ProtoError> {
        let values = split_fields(self.bytes, fields.len())?;
        visitor.visit_map(FieldsReader::<SINGLE> { names: fields, values, next: 0 })
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(self, _: &'static str, v: V) -> Result<V::Value, ProtoError> {
        v.visit_newtype_struct(self)
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string
        bytes byte_buf option unit unit_struct seq tuple
        tuple_struct map enum identifier
    }
}

struct FieldsReader<'de, const SINGLE: bool> {
    names: &'static [&'static str],
    values: Occurrences<'de>,
    next: usize,
}

impl<'de, const SINGLE: bool> MapAccess<'de> for FieldsReader<'de, SINGLE> {
    type Error = ProtoError;
    fn next_key_seed<K: de::DeserializeSeed<'de>>(&mut self, seed: K) -> Result<Option<K::Value>, ProtoError> {
        // Absent fields are left to serde, which names the one it misses.
        while self.next < self.names.len() && !self.values.iter().any(|(i, _)| *i == self.next) {
            self.next += 1;
        }
        match self.names.get(self.next) {
            Some(name) => seed.deserialize((*name).into_deserializer()).map(Some),
            None => Ok(None),
        }
    }
    fn next_value_seed<V: de::DeserializeSeed<'de>>(&mut self, seed: V) -> Result<V::Value, ProtoError> {
        let (field, name) = (self.next, self.names[self.next]);
        self.next += 1;
        seed.deserialize(ValueReader::<SINGLE> { occurrences: &self.values, field })
            .map_err(|e| ProtoError(format!("field `{name}`: {e}")))
    }
}

/// Deserializes one field from its occurrences (the last wins for a scalar, as protobuf says).
struct ValueReader<'a, 'de, const SINGLE: bool> {
    occurrences: &'a [(usize, Wire<'de>)],
    field: usize,
}

impl<'de, const SINGLE: bool> ValueReader<'_, 'de, SINGLE> {
    fn last(&self) -> Wire<'de> {
        let mut of_field = self.occurrences.iter().rev().filter(|(i, _)| *i == self.field);
        of_field.next().expect("fields with no occurrence are skipped").1
    }
    fn varint(&self) -> Result<u64, ProtoError> {
        match self.last() {
            Wire::Varint(v) => Ok(v),
            w => damaged(&format!("expected a varint, found {w:?}")),
        }
    }
}

fn to<T: TryFrom<u64>>(v: u64, what: &str) -> Result<T, ProtoError> {
    T::try_from(v).map_err(|_| ProtoError(format!("{v} does not fit a {what}")))
}

impl<'de, const SINGLE: bool> de::Deserializer<'de> for ValueReader<'_, 'de, SINGLE> {
    type Error = ProtoError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, ProtoError> {
        Err(ProtoError("a protobuf field needs its type to be read".into()))
    }
    fn deserialize_bool<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_bool(self.varint()? != 0)
    }
    fn deserialize_i8<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i16<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_i64(self.varint()? as i64)
    }
    fn deserialize_u8<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u8(to(self.varint()?, "u8")?)
    }
    fn deserialize_u16<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u16(to(self.varint()?, "u16")?)
    }
    fn deserialize_u32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u32(to(self.varint()?, "u32")?)
    }
    fn deserialize_u64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u64(self.varint()?)
    }
    fn deserialize_f32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        match self.last() {
            Wire::I32(b) => v.visit_f32(f32::from_bits(b)),
            w => damaged(&format!("expected a float, found {w:?}")),
        }
    }
    fn deserialize_f64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        match self.last() {
            Wire::I64(b) if !SINGLE => v.visit_f64(f64::from_bits(b)),
            Wire::I32(b) if SINGLE => v.visit_f64(f64::from(f32::from_bits(b))),
            w => damaged(&format!("expected a {}, found {w:?}", if SINGLE { "float" } else { "double" })),
        }
    }
    fn deserialize_str<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        match self.last() {
            Wire::Len(b) => match std::str::from_utf8(b) {
                Ok(s) => v.visit_borrowed_str(s),
                Err(_) => damaged("a string that is not UTF-8"),
            },
            w => damaged(&format!("expected a string, found {w:?}")),
        }
    }
    fn deserialize_string<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_str(v)
    }
    fn deserialize_tuple<V: Visitor<'de>>(self, len: usize, v: V) -> Result<V::Value, ProtoError> {
        v.visit_seq(Elements::<SINGLE> {
            occurrences: self.occurrences,
            field: self.field,
            next: 0,
            packed: &[],
            left: len,
        })
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, ProtoError> {
        match self.last() {
            Wire::Len(bytes) => MessageReader::<SINGLE> { bytes }.deserialize_struct(name, fields, v),
            w => damaged(&format!("expected a message, found {w:?}")),
        }
    }
    fn deserialize_newtype_struct<V: Visitor<'de>>(self, _: &'static str, v: V) -> Result<V::Value, ProtoError> {
        v.visit_newtype_struct(self)
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        i128 u128 char bytes byte_buf option unit unit_struct seq
        tuple_struct map enum identifier
    }
}

/// The elements of a repeated field: packed runs of numbers, or one occurrence per element.
struct Elements<'a, 'de, const SINGLE: bool> {
    occurrences: &'a [(usize, Wire<'de>)],
    field: usize,
    /// The next occurrence to look at (of any field).
    next: usize,
    /// The rest of the packed run being read.
    packed: &'de [u8],
    left: usize,
}

impl<'de, const SINGLE: bool> Elements<'_, 'de, SINGLE> {
    /// The next occurrence of this field, moving past it.
    fn next_occurrence(&mut self) -> Option<Wire<'de>> {
        while let Some((i, w)) = self.occurrences.get(self.next) {
            self.next += 1;
            if *i == self.field {
                return Some(*w);
            }
        }
        None
    }

    /// The next unpacked occurrence, or a packed run's bytes to read a number from.
    fn number(&mut self) -> Result<Number<'_, 'de>, ProtoError> {
        while self.packed.is_empty() {
            match self.next_occurrence() {
                None => return damaged("fewer elements than the array holds"),
                Some(Wire::Len(b)) => self.packed = b,
                Some(w) => return Ok(Number::Single(w)),
            }
        }
        Ok(Number::Packed(&mut self.packed))
    }
}

enum Number<'p, 'de> {
    Single(Wire<'de>),
    Packed(&'p mut &'de [u8]),
}

impl<'de, const SINGLE: bool> SeqAccess<'de> for Elements<'_, 'de, SINGLE> {
    type Error = ProtoError;
    fn next_element_seed<T: de::DeserializeSeed<'de>>(&mut self, seed: T) -> Result<Option<T::Value>, ProtoError> {
        if self.left == 0 {
            return Ok(None);
        }
        self.left -= 1;
        let value = seed.deserialize(ElementReader { elements: &mut *self })?;
        // A longer packed run is another layout (or doubles read as floats): not this array.
        if self.left == 0 && !self.packed.is_empty() {
            return damaged("a packed array of more elements than its type's");
        }
        Ok(Some(value))
    }
    fn size_hint(&self) -> Option<usize> {
        Some(self.left)
    }
}

struct ElementReader<'e, 'a, 'de, const SINGLE: bool> {
    elements: &'e mut Elements<'a, 'de, SINGLE>,
}

impl<'de, const SINGLE: bool> ElementReader<'_, '_, 'de, SINGLE> {
    fn varint(self) -> Result<u64, ProtoError> {
        match self.elements.number()? {
            Number::Packed(bytes) => read_varint(bytes),
            Number::Single(Wire::Varint(v)) => Ok(v),
            Number::Single(w) => damaged(&format!("expected a varint element, found {w:?}")),
        }
    }
    fn fixed<const N: usize>(self) -> Result<[u8; N], ProtoError> {
        match self.elements.number()? {
            Number::Packed(bytes) => Ok(take(bytes, N)?.try_into().expect("N bytes")),
            Number::Single(Wire::I64(b)) if N == 8 => Ok(b.to_le_bytes()[..N].try_into().expect("N bytes")),
            Number::Single(Wire::I32(b)) if N == 4 => Ok(b.to_le_bytes()[..N].try_into().expect("N bytes")),
            Number::Single(w) => damaged(&format!("expected a {N}-byte element, found {w:?}")),
        }
    }
}

impl<'de, const SINGLE: bool> de::Deserializer<'de> for ElementReader<'_, '_, 'de, SINGLE> {
    type Error = ProtoError;

    fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, ProtoError> {
        Err(ProtoError("a protobuf element needs its type to be read".into()))
    }
    fn deserialize_bool<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_bool(self.varint()? != 0)
    }
    fn deserialize_i8<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i16<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        self.deserialize_i64(v)
    }
    fn deserialize_i64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_i64(self.varint()? as i64)
    }
    fn deserialize_u8<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u8(to(self.varint()?, "u8")?)
    }
    fn deserialize_u16<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u16(to(self.varint()?, "u16")?)
    }
    fn deserialize_u32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u32(to(self.varint()?, "u32")?)
    }
    fn deserialize_u64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_u64(self.varint()?)
    }
    fn deserialize_f32<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_f32(f32::from_le_bytes(self.fixed::<4>()?))
    }
    fn deserialize_f64<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        if SINGLE {
            v.visit_f64(f64::from(f32::from_le_bytes(self.fixed::<4>()?)))
        } else {
            v.visit_f64(f64::from_le_bytes(self.fixed::<8>()?))
        }
    }
    fn deserialize_struct<V: Visitor<'de>>(
        self,
        name: &'static str,
        fields: &'static [&'static str],
        v: V,
    ) -> Result<V::Value, ProtoError> {
        match self.elements.next_occurrence() {
            Some(Wire::Len(bytes)) => MessageReader::<SINGLE> { bytes }.deserialize_struct(name, fields, v),
            Some(w) => damaged(&format!("expected a message element, found {w:?}")),
            None => damaged("fewer elements than the array holds"),
        }
    }
    fn deserialize_ignored_any<V: Visitor<'de>>(self, v: V) -> Result<V::Value, ProtoError> {
        v.visit_unit()
    }

    serde::forward_to_deserialize_any! {
        i128 u128 char str string bytes byte_buf option unit unit_struct seq tuple
        tuple_struct map enum identifier newtype_struct
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost_types::FileDescriptorSet;
    use rig_contract::msg::*;

    fn round_trip<T: Serialize + DeserializeOwned + PartialEq + std::fmt::Debug>(m: &T) -> T {
        let mut buf = Vec::new();
        encode(m, &mut buf).unwrap();
        decode(&buf).unwrap()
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
        encode_with(&s, &mut single, Floats::Single).unwrap();
        encode(&s, &mut double).unwrap();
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
        encode_with(&i, &mut buf, Floats::Single).unwrap();
        let back: AttitudeInternals = decode_with(&buf, Floats::Single).unwrap();
        assert_eq!((back.pitch.e, back.pitch.s, back.thrust_n), (f32_of(third), f32_of(-2.5e-7), f32_of(14.715)));
        // Read with the wrong width: an error naming the field, never a wrong value or a panic.
        let e = decode::<PlantState>(&single).unwrap_err().to_string();
        assert!(e.contains("position_m") || e.contains("rotor_rpm") || e.contains("euler_rad"), "{e}");
        assert!(decode_with::<PlantState>(&double, Floats::Single).is_err());
        // The schema declares `float` for every f64, nested ones included, and leaves the rest.
        let shape = Shape::of::<AttitudeInternals>().unwrap();
        let set = FileDescriptorSet::decode(descriptor_set_with(&shape, Floats::Single).as_slice()).unwrap();
        let ty = |m: &str, f: &str| {
            let m = set.file[0].message_type.iter().find(|d| d.name() == m).unwrap();
            m.field.iter().find(|d| d.name() == f).unwrap().r#type()
        };
        assert_eq!((ty("AxisInternals", "e"), ty("AttitudeInternals", "thrust_n")), (Type::Float, Type::Float));
        assert_eq!(ty("AttitudeInternals", "source_state_seq"), Type::Uint64);
    }

    #[test]
    fn the_schema_names_every_field_and_nested_message() {
        let shape = Shape::of::<PlantState>().unwrap();
        let set = FileDescriptorSet::decode(descriptor_set(&shape).as_slice()).unwrap();
        let file = &set.file[0];
        assert_eq!(file.package(), "rig");
        let names: Vec<&str> = file.message_type.iter().map(|m| m.name()).collect();
        assert_eq!(names, ["PlantState", "Header"]);
        let state = &file.message_type[0];
        let position = state.field.iter().find(|f| f.name() == "position_m").unwrap();
        assert_eq!((position.label(), position.r#type()), (Label::Repeated, Type::Double));
        let header = state.field.iter().find(|f| f.name() == "header").unwrap();
        assert_eq!((header.r#type(), header.type_name()), (Type::Message, ".rig.Header"));
    }

    #[test]
    fn damaged_bytes_are_errors_not_panics() {
        let s = PlantState { position_m: [1.0, 2.0, 3.0], ..Default::default() };
        let mut buf = Vec::new();
        encode(&s, &mut buf).unwrap();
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
    }

    #[test]
    fn unpacked_and_reordered_fields_decode_as_protobuf_allows() {
        // RotorCommand written by prost-style code: rotor_rpm unpacked, fields reversed.
        let shape = Shape::of::<RotorCommand>().unwrap();
        let rpm_field = shape.fields.iter().position(|f| f.name == "rotor_rpm").unwrap() as u32 + 1;
        let mut buf = Vec::new();
        for x in [1.0f64, 2.0, 3.0, 4.0] {
            put_key(&mut buf, rpm_field, I64);
            buf.extend_from_slice(&x.to_le_bytes());
        }
        let mut full = Vec::new();
        encode(&RotorCommand::default(), &mut full).unwrap();
        buf.extend_from_slice(&full); // later packed occurrence of rotor_rpm adds 4 more zeros: ignored
        let back: RotorCommand = decode(&buf).unwrap();
        assert_eq!(back.rotor_rpm, [1.0, 2.0, 3.0, 4.0]);
    }
}
