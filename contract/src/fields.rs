//! Each message's fields, listed at compile time: what a codec that writes every field walks (the
//! log's protobuf, `rig_recorder::proto`), without tracing values at run time.
//!
//! `#[derive(Fields)]` (crate `rig-contract-derive`) implements [`Fields`] for a layout of
//! [`crate::msg`]: its [`Schema`] (names and kinds, in declaration order; field `i` is number
//! `i + 1`), a writer that hands each field to a [`FieldWriter`], and a reader that asks a
//! [`FieldReader`] for each. What a field is comes from its type's [`FieldType`]: the integers
//! and floats the layouts use, fixed arrays of them, and other `Fields` structs (nested messages).
//! A layout that needs a type not listed here fails to compile, naming it.
//! [`crate::msg::RunEvent`] implements `Fields` by hand: its text is a string on the wire.

pub use rig_contract_derive::Fields;

/// A message type's fields, in wire order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Schema {
    /// The type's name (`PlantState`).
    pub name: &'static str,
    pub fields: &'static [Field],
}

/// One field: its name, what it holds, and its length when it is a fixed array.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Field {
    pub name: &'static str,
    pub kind: Kind,
    pub array: Option<usize>,
}

/// What one field (or each element of an array field) holds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kind {
    Scalar(Scalar),
    Message(&'static Schema),
}

/// The scalar kinds the layouts use.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scalar {
    F64,
    U64,
    U32,
    I64,
    /// UTF-8 text ([`crate::msg::RunEvent`]'s).
    Str,
}

/// A message whose fields a codec can walk: implemented by `#[derive(Fields)]`.
pub trait Fields: Sized {
    const SCHEMA: Schema;
    /// Hands every field to `w`, in order, with its number.
    fn write_fields<W: FieldWriter>(&self, w: &mut W);
    /// Asks `r` for every field, in order, by number and name.
    fn read_fields<R: FieldReader>(r: &mut R) -> Result<Self, R::Error>;
}

/// What a field of type `Self` is, and which [`FieldWriter`] / [`FieldReader`] method it takes.
pub trait FieldType: Sized {
    const KIND: Kind;
    /// The length of a fixed array; `None` for one value.
    const ARRAY: Option<usize> = None;
    fn write<W: FieldWriter>(&self, number: u32, w: &mut W);
    fn read<R: FieldReader>(number: u32, name: &'static str, r: &mut R) -> Result<Self, R::Error>;
}

/// Receives a message's fields (an encoder).
pub trait FieldWriter {
    fn u64(&mut self, number: u32, v: u64);
    fn u32(&mut self, number: u32, v: u32);
    fn i64(&mut self, number: u32, v: i64);
    fn f64(&mut self, number: u32, v: f64);
    fn str(&mut self, number: u32, v: &str);
    fn u64s(&mut self, number: u32, v: &[u64]);
    fn u32s(&mut self, number: u32, v: &[u32]);
    fn f64s(&mut self, number: u32, v: &[f64]);
    fn message<T: Fields>(&mut self, number: u32, v: &T);
}

/// Gives a message's fields (a decoder); `name` is for its errors.
pub trait FieldReader {
    type Error;
    fn u64(&mut self, number: u32, name: &'static str) -> Result<u64, Self::Error>;
    fn u32(&mut self, number: u32, name: &'static str) -> Result<u32, Self::Error>;
    fn i64(&mut self, number: u32, name: &'static str) -> Result<i64, Self::Error>;
    fn f64(&mut self, number: u32, name: &'static str) -> Result<f64, Self::Error>;
    fn str(&mut self, number: u32, name: &'static str) -> Result<&str, Self::Error>;
    fn u64s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[u64; N], Self::Error>;
    fn u32s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[u32; N], Self::Error>;
    fn f64s<const N: usize>(&mut self, number: u32, name: &'static str) -> Result<[f64; N], Self::Error>;
    fn message<T: Fields>(&mut self, number: u32, name: &'static str) -> Result<T, Self::Error>;
}

macro_rules! scalar {
    ($($t:ident: $kind:ident, $many:ident;)*) => {$(
        impl FieldType for $t {
            const KIND: Kind = Kind::Scalar(Scalar::$kind);
            #[inline]
            fn write<W: FieldWriter>(&self, number: u32, w: &mut W) {
                w.$t(number, *self)
            }
            #[inline]
            fn read<R: FieldReader>(number: u32, name: &'static str, r: &mut R) -> Result<Self, R::Error> {
                r.$t(number, name)
            }
        }
        impl<const N: usize> FieldType for [$t; N] {
            const KIND: Kind = Kind::Scalar(Scalar::$kind);
            const ARRAY: Option<usize> = Some(N);
            #[inline]
            fn write<W: FieldWriter>(&self, number: u32, w: &mut W) {
                w.$many(number, self)
            }
            #[inline]
            fn read<R: FieldReader>(number: u32, name: &'static str, r: &mut R) -> Result<Self, R::Error> {
                r.$many::<N>(number, name)
            }
        }
    )*};
}

scalar! {
    u64: U64, u64s;
    u32: U32, u32s;
    f64: F64, f64s;
}

impl FieldType for i64 {
    const KIND: Kind = Kind::Scalar(Scalar::I64);
    #[inline]
    fn write<W: FieldWriter>(&self, number: u32, w: &mut W) {
        w.i64(number, *self)
    }
    #[inline]
    fn read<R: FieldReader>(number: u32, name: &'static str, r: &mut R) -> Result<Self, R::Error> {
        r.i64(number, name)
    }
}
