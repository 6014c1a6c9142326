//! Numeric arrays and their wire form, the ndarray extension (SPEC.md 3.2).
//!
//! Decoding copies the elements out of the receive buffer into an owned `Vec<T>`, so a decoded
//! array stays valid for as long as you keep it; no element is boxed.

use std::fmt;

use serde::de::{self, Deserializer, SeqAccess, Visitor};
use serde::ser::{SerializeTuple, Serializer};
use serde::{Deserialize, Serialize};

/// The msgpack extension type that carries an ndarray.
pub const NDARRAY_EXT: i8 = 1;
/// The largest number of dimensions an ndarray may have.
pub const MAX_NDIM: usize = 32;

/// The element types an ndarray may have, with their wire codes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Dtype {
    Bool = 1,
    Int8 = 2,
    Uint8 = 3,
    Int16 = 4,
    Uint16 = 5,
    Int32 = 6,
    Uint32 = 7,
    Int64 = 8,
    Uint64 = 9,
    Float32 = 10,
    Float64 = 11,
}

impl Dtype {
    /// The dtype of a wire code, if the code is assigned.
    pub fn from_code(code: u8) -> Option<Dtype> {
        use Dtype::*;
        Some(match code {
            1 => Bool,
            2 => Int8,
            3 => Uint8,
            4 => Int16,
            5 => Uint16,
            6 => Int32,
            7 => Uint32,
            8 => Int64,
            9 => Uint64,
            10 => Float32,
            11 => Float64,
            _ => return None,
        })
    }

    /// Bytes per element.
    pub fn itemsize(self) -> usize {
        use Dtype::*;
        match self {
            Bool | Int8 | Uint8 => 1,
            Int16 | Uint16 => 2,
            Int32 | Uint32 | Float32 => 4,
            Int64 | Uint64 | Float64 => 8,
        }
    }

    /// The name SPEC.md uses (numpy's): `"float64"`, `"bool"`, ...
    pub fn name(self) -> &'static str {
        use Dtype::*;
        match self {
            Bool => "bool",
            Int8 => "int8",
            Uint8 => "uint8",
            Int16 => "int16",
            Uint16 => "uint16",
            Int32 => "int32",
            Uint32 => "uint32",
            Int64 => "int64",
            Uint64 => "uint64",
            Float32 => "float32",
            Float64 => "float64",
        }
    }

    /// The dtype called `name`, if any.
    pub fn from_name(name: &str) -> Option<Dtype> {
        (1..=11)
            .filter_map(Dtype::from_code)
            .find(|dtype| dtype.name() == name)
    }
}

/// A Rust type that can be an ndarray element.
pub trait Element: Copy + PartialEq + fmt::Debug + 'static {
    /// The wire dtype of this type.
    const DTYPE: Dtype;
    /// Reads one element from `itemsize` little-endian bytes (already checked to be valid).
    fn read_le(bytes: &[u8]) -> Self;
    /// Appends the element's little-endian bytes.
    fn write_le(self, out: &mut Vec<u8>);
    /// The element as a float (rounded for 64-bit integers beyond 2^53).
    fn to_f64(self) -> f64;
}

/// `canonical` maps a value to the one it is written as: itself, except that every float NaN
/// is written as the one quiet NaN, so encodings stay deterministic.
macro_rules! element {
    ($type:ty, $dtype:ident, $canonical:expr) => {
        impl Element for $type {
            const DTYPE: Dtype = Dtype::$dtype;
            fn read_le(bytes: &[u8]) -> Self {
                <$type>::from_le_bytes(
                    bytes
                        .try_into()
                        .expect("element width checked by the caller"),
                )
            }
            fn write_le(self, out: &mut Vec<u8>) {
                let canonical: fn($type) -> $type = $canonical;
                out.extend_from_slice(&canonical(self).to_le_bytes());
            }
            fn to_f64(self) -> f64 {
                self as f64
            }
        }
    };
}

element!(i8, Int8, |v| v);
element!(u8, Uint8, |v| v);
element!(i16, Int16, |v| v);
element!(u16, Uint16, |v| v);
element!(i32, Int32, |v| v);
element!(u32, Uint32, |v| v);
element!(i64, Int64, |v| v);
element!(u64, Uint64, |v| v);
element!(f32, Float32, |v| if v.is_nan() { f32::NAN } else { v });
element!(f64, Float64, |v| if v.is_nan() { f64::NAN } else { v });

impl Element for bool {
    const DTYPE: Dtype = Dtype::Bool;
    fn read_le(bytes: &[u8]) -> Self {
        bytes[0] == 1
    }
    fn write_le(self, out: &mut Vec<u8>) {
        out.push(self as u8);
    }
    fn to_f64(self) -> f64 {
        f64::from(u8::from(self))
    }
}

/// An n-dimensional array of one element type, in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array<T> {
    shape: Vec<usize>,
    data: Vec<T>,
}

/// Why an array could not be built or decoded.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ArrayError(pub String);

impl fmt::Display for ArrayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ArrayError {}

impl<T: Element> Array<T> {
    /// An array of `shape` holding `data` in row-major order.
    ///
    /// # Errors
    ///
    /// When `data.len()` is not the product of `shape`, or `shape` has more than 32 dimensions
    /// or one that does not fit a `u32`.
    ///
    /// # Examples
    ///
    /// ```
    /// let states = rlbench::Array::new(vec![2, 2], vec![-0.5, 0.0, -0.4, 0.01]).unwrap();
    /// assert_eq!(states.shape(), &[2, 2]);
    /// assert!(rlbench::Array::new(vec![3], vec![1.0]).is_err());
    /// ```
    pub fn new(shape: Vec<usize>, data: Vec<T>) -> Result<Self, ArrayError> {
        if shape.len() > MAX_NDIM || shape.iter().any(|&dim| u32::try_from(dim).is_err()) {
            return Err(ArrayError(format!(
                "shape {shape:?} cannot travel: at most 32 dimensions of u32"
            )));
        }
        let count = shape
            .iter()
            .try_fold(1usize, |count, &dim| count.checked_mul(dim));
        if count != Some(data.len()) {
            return Err(ArrayError(format!(
                "{} elements do not fill shape {shape:?}",
                data.len()
            )));
        }
        Ok(Array { shape, data })
    }

    /// A 1-d array.
    pub fn vector(data: Vec<T>) -> Self {
        Array {
            shape: vec![data.len()],
            data,
        }
    }

    /// A 0-d array holding one value.
    pub fn scalar(value: T) -> Self {
        Array {
            shape: Vec::new(),
            data: vec![value],
        }
    }

    /// The dimensions, outermost first.
    pub fn shape(&self) -> &[usize] {
        &self.shape
    }

    /// Every element, row-major.
    pub fn data(&self) -> &[T] {
        &self.data
    }

    /// The elements, consuming the array.
    pub fn into_data(self) -> Vec<T> {
        self.data
    }

    /// The size of the first axis (the batch size N); 1 for a 0-d array.
    pub fn len(&self) -> usize {
        self.shape.first().copied().unwrap_or(1)
    }

    /// Whether the first axis is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The elements of item `index` along the first axis (one element for a 1-d array).
    ///
    /// # Panics
    ///
    /// When `index` is not below `len()`.
    pub fn row(&self, index: usize) -> &[T] {
        let width: usize = self.shape.iter().skip(1).product();
        &self.data[index * width..(index + 1) * width]
    }

    /// The items at `rows` along the first axis, in that order (repeats allowed): how a planner
    /// gathers the states it expands.
    ///
    /// # Panics
    ///
    /// When a row is not below `len()`, or the array is 0-d.
    ///
    /// # Examples
    ///
    /// ```
    /// let states = rlbench::Array::new(vec![2, 2], vec![1, 2, 3, 4]).unwrap();
    /// assert_eq!(states.select(&[1, 1, 0]).data(), &[3, 4, 3, 4, 1, 2]);
    /// ```
    pub fn select(&self, rows: &[usize]) -> Self {
        assert!(!self.shape.is_empty(), "a 0-d array has no rows");
        let mut shape = self.shape.clone();
        shape[0] = rows.len();
        let data = rows
            .iter()
            .flat_map(|&row| self.row(row).iter().copied())
            .collect();
        Array { shape, data }
    }

    fn payload(&self) -> Vec<u8> {
        let header = padded(4 + 4 * self.shape.len());
        let mut out = Vec::with_capacity(header + self.data.len() * T::DTYPE.itemsize());
        out.extend_from_slice(&[T::DTYPE as u8, self.shape.len() as u8, 0, 0]);
        for &dim in &self.shape {
            out.extend_from_slice(&(dim as u32).to_le_bytes());
        }
        out.resize(header, 0);
        for &element in &self.data {
            element.write_le(&mut out);
        }
        out
    }
}

fn padded(length: usize) -> usize {
    (length + 7) & !7
}

/// An ndarray of any dtype: what a field whose dtype the space decides holds.
#[derive(Debug, Clone, PartialEq)]
pub enum NdArray {
    Bool(Array<bool>),
    Int8(Array<i8>),
    Uint8(Array<u8>),
    Int16(Array<i16>),
    Uint16(Array<u16>),
    Int32(Array<i32>),
    Uint32(Array<u32>),
    Int64(Array<i64>),
    Uint64(Array<u64>),
    Float32(Array<f32>),
    Float64(Array<f64>),
}

macro_rules! each_array {
    ($value:expr, $array:ident => $body:expr) => {
        match $value {
            NdArray::Bool($array) => $body,
            NdArray::Int8($array) => $body,
            NdArray::Uint8($array) => $body,
            NdArray::Int16($array) => $body,
            NdArray::Uint16($array) => $body,
            NdArray::Int32($array) => $body,
            NdArray::Uint32($array) => $body,
            NdArray::Int64($array) => $body,
            NdArray::Uint64($array) => $body,
            NdArray::Float32($array) => $body,
            NdArray::Float64($array) => $body,
        }
    };
}

macro_rules! conversions {
    ($($variant:ident $type:ty, $as:ident;)*) => {
        $(
            impl From<Array<$type>> for NdArray {
                fn from(array: Array<$type>) -> Self {
                    NdArray::$variant(array)
                }
            }

            impl TryFrom<NdArray> for Array<$type> {
                type Error = ArrayError;
                fn try_from(array: NdArray) -> Result<Self, ArrayError> {
                    match array {
                        NdArray::$variant(array) => Ok(array),
                        other => Err(ArrayError(format!(
                            "expected a {} array, got {}", Dtype::$variant.name(), other.dtype().name()))),
                    }
                }
            }
        )*

        impl NdArray {
            $(
                /// The typed array, if this is its dtype.
                pub fn $as(&self) -> Option<&Array<$type>> {
                    match self {
                        NdArray::$variant(array) => Some(array),
                        _ => None,
                    }
                }
            )*
        }
    };
}

conversions! {
    Bool bool, as_bool;
    Int8 i8, as_i8;
    Uint8 u8, as_u8;
    Int16 i16, as_i16;
    Uint16 u16, as_u16;
    Int32 i32, as_i32;
    Uint32 u32, as_u32;
    Int64 i64, as_i64;
    Uint64 u64, as_u64;
    Float32 f32, as_f32;
    Float64 f64, as_f64;
}

impl NdArray {
    /// The element type.
    pub fn dtype(&self) -> Dtype {
        each_array!(self, array => element_dtype(array))
    }

    /// The dimensions, outermost first.
    pub fn shape(&self) -> &[usize] {
        each_array!(self, array => array.shape())
    }

    /// The size of the first axis (the batch size N).
    pub fn len(&self) -> usize {
        each_array!(self, array => array.len())
    }

    /// Whether the first axis is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The items at `rows` along the first axis (see [`Array::select`]).
    ///
    /// # Panics
    ///
    /// When a row is not below `len()`, or the array is 0-d.
    pub fn select(&self, rows: &[usize]) -> NdArray {
        each_array!(self, array => array.select(rows).into())
    }

    /// Every element as a float, row-major (64-bit integers beyond 2^53 are rounded).
    pub fn to_f64_vec(&self) -> Vec<f64> {
        each_array!(self, array => array.data().iter().map(|element| element.to_f64()).collect())
    }

    /// Every element as an i64, for integer and bool arrays (`None` for floats or uint64 values
    /// above `i64::MAX`).
    pub fn to_i64_vec(&self) -> Option<Vec<i64>> {
        fn all<T: Copy>(data: &[T], convert: impl Fn(T) -> Option<i64>) -> Option<Vec<i64>> {
            data.iter().map(|&element| convert(element)).collect()
        }
        match self {
            NdArray::Bool(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Int8(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Uint8(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Int16(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Uint16(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Int32(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Uint32(a) => all(a.data(), |x| Some(i64::from(x))),
            NdArray::Int64(a) => Some(a.data().to_vec()),
            NdArray::Uint64(a) => all(a.data(), |x| i64::try_from(x).ok()),
            NdArray::Float32(_) | NdArray::Float64(_) => None,
        }
    }

    /// The extension payload of SPEC.md 3.2.
    pub fn to_payload(&self) -> Vec<u8> {
        each_array!(self, array => array.payload())
    }

    /// Decodes an extension payload of SPEC.md 3.2.
    ///
    /// # Errors
    ///
    /// On an unknown dtype code, ndim above 32, non-zero reserved or padding bytes, a bool byte
    /// other than 0 or 1, or a data length that does not match the shape.
    pub fn from_payload(payload: &[u8]) -> Result<NdArray, ArrayError> {
        let (dtype, shape, offset) = check_payload(payload)?;
        let data = &payload[offset..];
        Ok(match dtype {
            Dtype::Bool => NdArray::Bool(elements(shape, data)),
            Dtype::Int8 => NdArray::Int8(elements(shape, data)),
            Dtype::Uint8 => NdArray::Uint8(elements(shape, data)),
            Dtype::Int16 => NdArray::Int16(elements(shape, data)),
            Dtype::Uint16 => NdArray::Uint16(elements(shape, data)),
            Dtype::Int32 => NdArray::Int32(elements(shape, data)),
            Dtype::Uint32 => NdArray::Uint32(elements(shape, data)),
            Dtype::Int64 => NdArray::Int64(elements(shape, data)),
            Dtype::Uint64 => NdArray::Uint64(elements(shape, data)),
            Dtype::Float32 => NdArray::Float32(elements(shape, data)),
            Dtype::Float64 => NdArray::Float64(elements(shape, data)),
        })
    }
}

fn element_dtype<T: Element>(_: &Array<T>) -> Dtype {
    T::DTYPE
}

fn elements<T: Element>(shape: Vec<usize>, data: &[u8]) -> Array<T> {
    let data = data
        .chunks_exact(T::DTYPE.itemsize())
        .map(T::read_le)
        .collect();
    Array { shape, data }
}

/// Checks an ndarray payload without decoding it; returns its dtype, shape and data offset.
pub(crate) fn check_payload(payload: &[u8]) -> Result<(Dtype, Vec<usize>, usize), ArrayError> {
    let (dtype, shape, offset) = parse_header(payload)?;
    if dtype == Dtype::Bool && payload[offset..].iter().any(|&byte| byte > 1) {
        return Err(ArrayError(
            "malformed ndarray: a bool element must be the byte 0 or 1".into(),
        ));
    }
    Ok((dtype, shape, offset))
}

fn parse_header(payload: &[u8]) -> Result<(Dtype, Vec<usize>, usize), ArrayError> {
    let fail = |why: &str| Err(ArrayError(format!("malformed ndarray: {why}")));
    if payload.len() < 4 {
        return fail("shorter than its 4-byte header");
    }
    let Some(dtype) = Dtype::from_code(payload[0]) else {
        return fail(&format!("unknown dtype code {}", payload[0]));
    };
    let ndim = usize::from(payload[1]);
    if ndim > MAX_NDIM {
        return fail(&format!("ndim {ndim} exceeds 32"));
    }
    if payload[2] != 0 || payload[3] != 0 {
        return fail("reserved bytes are not zero");
    }
    let offset = padded(4 + 4 * ndim);
    if payload.len() < offset {
        return fail("shorter than its shape");
    }
    if payload[4 + 4 * ndim..offset].iter().any(|&byte| byte != 0) {
        return fail("padding is not zero");
    }
    let shape: Vec<usize> = payload[4..4 + 4 * ndim]
        .chunks_exact(4)
        .map(|dim| u32::from_le_bytes(dim.try_into().expect("4 bytes")) as usize)
        .collect();
    // itemsize times the non-zero dimensions stays below 2^63, even with no elements (SPEC 3.2).
    let nonzero_bytes = shape
        .iter()
        .filter(|&&dim| dim != 0)
        .try_fold(dtype.itemsize() as u64, |bytes, &dim| {
            bytes.checked_mul(dim as u64)
        });
    if nonzero_bytes.is_none_or(|bytes| bytes > i64::MAX as u64) {
        return fail(&format!(
            "shape {shape:?} of {} is too large for any machine",
            dtype.name()
        ));
    }
    let bytes = if shape.contains(&0) {
        Some(0)
    } else {
        nonzero_bytes
    };
    if bytes != Some((payload.len() - offset) as u64) {
        return fail(&format!(
            "{} data bytes do not fill shape {shape:?} of {}",
            payload.len() - offset,
            dtype.name()
        ));
    }
    Ok((dtype, shape, offset))
}

/// The raw `(type, payload)` of any msgpack extension, as rmp-serde hands it over.
pub(crate) struct ExtParts {
    pub tag: i8,
    pub data: Vec<u8>,
}

struct RawBytes<'a>(&'a [u8]);

impl Serialize for RawBytes<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(self.0)
    }
}

/// Writes an extension through rmp-serde's extension convention.
pub(crate) fn serialize_ext<S: Serializer>(
    serializer: S,
    tag: i8,
    data: &[u8],
) -> Result<S::Ok, S::Error> {
    struct Ext<'a>(i8, &'a [u8]);
    impl Serialize for Ext<'_> {
        fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
            let mut fields = serializer.serialize_tuple(2)?;
            fields.serialize_element(&self.0)?;
            fields.serialize_element(&RawBytes(self.1))?;
            fields.end()
        }
    }
    serializer.serialize_newtype_struct(rmp_serde::MSGPACK_EXT_STRUCT_NAME, &Ext(tag, data))
}

impl<'de> Deserialize<'de> for ExtParts {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_tuple(2, ExtPartsVisitor)
    }
}

struct ExtPartsVisitor;

impl<'de> Visitor<'de> for ExtPartsVisitor {
    type Value = ExtParts;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("a msgpack extension")
    }
    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<ExtParts, A::Error> {
        let tag = seq
            .next_element::<i8>()?
            .ok_or_else(|| de::Error::invalid_length(0, &self))?;
        let data = seq
            .next_element::<ByteBuf>()?
            .ok_or_else(|| de::Error::invalid_length(1, &self))?;
        Ok(ExtParts { tag, data: data.0 })
    }
}

struct ByteBuf(Vec<u8>);

impl<'de> Deserialize<'de> for ByteBuf {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct BytesVisitor;
        impl<'de> Visitor<'de> for BytesVisitor {
            type Value = ByteBuf;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("bytes")
            }
            fn visit_bytes<E: de::Error>(self, bytes: &[u8]) -> Result<ByteBuf, E> {
                Ok(ByteBuf(bytes.to_vec()))
            }
        }
        deserializer.deserialize_bytes(BytesVisitor)
    }
}

/// An extension that must be an ndarray, decoded.
pub(crate) fn ndarray_from_ext<E: de::Error>(parts: ExtParts) -> Result<NdArray, E> {
    if parts.tag != NDARRAY_EXT {
        return Err(E::custom(format!(
            "expected an ndarray, got extension type {}",
            parts.tag
        )));
    }
    NdArray::from_payload(&parts.data).map_err(E::custom)
}

impl Serialize for NdArray {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serialize_ext(serializer, NDARRAY_EXT, &self.to_payload())
    }
}

struct NdArrayVisitor;

impl<'de> Visitor<'de> for NdArrayVisitor {
    type Value = NdArray;
    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str("an ndarray extension")
    }
    fn visit_newtype_struct<D: Deserializer<'de>>(
        self,
        deserializer: D,
    ) -> Result<NdArray, D::Error> {
        ndarray_from_ext(ExtParts::deserialize(deserializer)?)
    }
    fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<NdArray, A::Error> {
        ndarray_from_ext(ExtPartsVisitor.visit_seq(seq)?)
    }
}

impl<'de> Deserialize<'de> for NdArray {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        deserializer.deserialize_newtype_struct(rmp_serde::MSGPACK_EXT_STRUCT_NAME, NdArrayVisitor)
    }
}

impl<T: Element> Serialize for Array<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serialize_ext(serializer, NDARRAY_EXT, &self.payload())
    }
}

impl<'de, T: Element> Deserialize<'de> for Array<T>
where
    Array<T>: TryFrom<NdArray, Error = ArrayError>,
{
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        Array::try_from(NdArray::deserialize(deserializer)?).map_err(de::Error::custom)
    }
}
