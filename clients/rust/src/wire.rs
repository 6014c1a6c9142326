//! The byte level (SPEC.md 2.1 and 3): message bodies and length-prefixed frames.
//!
//! Messages are typed structs encoded with rmp-serde; ndarrays ride on rmp-serde's extension
//! convention (`rmp_serde::MSGPACK_EXT_STRUCT_NAME`). Before a body is decoded, [`validate`]
//! walks its bytes once without allocating for the elements, enforcing what serde alone would
//! let through: exactly one value, str keys that never repeat, well-formed ndarrays and a str
//! `type`.

use std::io::{Read, Write};

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::error::{Error, Result};
use crate::ndarray::{check_payload, NDARRAY_EXT};
use crate::value::Value;

/// The largest frame body a v1 peer must accept (64 MiB).
pub const MAX_FRAME: usize = 64 * 1024 * 1024;

/// Deeper nesting than this is refused rather than risk the stack.
const MAX_DEPTH: usize = 512;

/// Encodes a value or message as msgpack: structs become maps with their fields in declaration
/// order, integers take their shortest form, floats are always float 64.
///
/// # Errors
///
/// Only for values that cannot travel (an integer outside -2^63 ..= 2^64-1).
///
/// # Examples
///
/// ```
/// use rlbench::{Array, Value};
/// let step = Value::Map(vec![
///     ("type".into(), Value::Str("step".into())),
///     ("id".into(), Value::Int(3)),
///     ("actions".into(), Value::NdArray(Array::vector(vec![1i64]).into())),
/// ]);
/// let body = rlbench::wire::encode(&step).unwrap();
/// assert_eq!(body.len(), 41); // SPEC.md 3.3
/// ```
pub fn encode<T: Serialize + ?Sized>(message: &T) -> Result<Vec<u8>> {
    rmp_serde::to_vec_named(message)
        .map_err(|error| Error::Usage(format!("cannot encode: {error}")))
}

/// Decodes one message body into `T`, after [`validate`].
///
/// # Errors
///
/// [`Error::Decode`] when the body is not a valid message or does not have the fields of `T`.
pub fn decode<T: DeserializeOwned>(body: &[u8]) -> Result<T> {
    validate(body)?;
    rmp_serde::from_slice(body).map_err(|error| Error::Decode(error.to_string()))
}

/// Decodes one bare msgpack value (no message rules at the top level, but the map, str and
/// ndarray rules everywhere).
///
/// # Errors
///
/// [`Error::Decode`] on bytes that are not exactly one valid value.
///
/// # Examples
///
/// ```
/// use rlbench::Value;
/// assert_eq!(rlbench::wire::decode_value(&[0xcd, 0x01, 0x00]).unwrap(), Value::Int(256));
/// assert!(rlbench::wire::decode_value(&[0xc1]).is_err());
/// ```
pub fn decode_value(bytes: &[u8]) -> Result<Value> {
    let mut walker = Walker { bytes, position: 0 };
    walker.value(0)?;
    walker.finish()?;
    rmp_serde::from_slice(bytes).map_err(|error| Error::Decode(error.to_string()))
}

/// Checks that `body` is a valid message (SPEC.md 2.1) and returns its `type`.
///
/// # Errors
///
/// [`Error::Decode`] naming the first rule the body breaks.
///
/// # Examples
///
/// ```
/// let ping = [0x81, 0xa4, b't', b'y', b'p', b'e', 0xa4, b'p', b'i', b'n', b'g'];
/// assert_eq!(rlbench::wire::validate(&ping).unwrap(), "ping");
/// assert!(rlbench::wire::validate(&ping[..10]).is_err());
/// ```
pub fn validate(body: &[u8]) -> Result<&str> {
    inspect(body).map(|(message_type, _)| message_type)
}

/// [`validate`], also returning the bytes of the top-level `id`, if any.
pub(crate) fn inspect(body: &[u8]) -> Result<(&str, Option<&[u8]>)> {
    let mut walker = Walker {
        bytes: body,
        position: 0,
    };
    let (message_type, id) = walker.message()?;
    walker.finish()?;
    let message_type =
        message_type.ok_or_else(|| Error::Decode("a message needs a str 'type' field".into()))?;
    Ok((message_type, id))
}

/// What a value turned out to be, as far as the message rules care.
enum Kind<'a> {
    Str(&'a str),
    Other,
}

struct Walker<'a> {
    bytes: &'a [u8],
    position: usize,
}

fn malformed<T>(why: impl Into<String>) -> Result<T> {
    Err(Error::Decode(why.into()))
}

impl<'a> Walker<'a> {
    fn take(&mut self, count: usize) -> Result<&'a [u8]> {
        let end = self
            .position
            .checked_add(count)
            .filter(|&end| end <= self.bytes.len());
        let Some(end) = end else {
            return malformed("the body ends inside a value");
        };
        let taken = &self.bytes[self.position..end];
        self.position = end;
        Ok(taken)
    }

    fn byte(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }

    fn length(&mut self, width: usize) -> Result<usize> {
        let bytes = self.take(width)?;
        Ok(bytes
            .iter()
            .fold(0usize, |length, &byte| (length << 8) | usize::from(byte)))
    }

    fn finish(&self) -> Result<()> {
        if self.position != self.bytes.len() {
            return malformed(format!(
                "{} bytes follow the value",
                self.bytes.len() - self.position
            ));
        }
        Ok(())
    }

    /// The top level: a map whose `type` is a str; returns it and the bytes of `id`.
    fn message(&mut self) -> Result<(Option<&'a str>, Option<&'a [u8]>)> {
        let marker = self.byte()?;
        let entries = match marker {
            0x80..=0x8f => usize::from(marker & 0x0f),
            0xde => self.length(2)?,
            0xdf => self.length(4)?,
            _ => return malformed("a message must be a msgpack map"),
        };
        let (mut message_type, mut id) = (None, None);
        self.entries(entries, 1, |key, kind, bytes| {
            match (key, kind) {
                ("type", Kind::Str(text)) => message_type = Some(text),
                ("type", Kind::Other) => return malformed("'type' must be a str"),
                ("id", _) => id = Some(bytes),
                _ => {}
            }
            Ok(())
        })?;
        Ok((message_type, id))
    }

    fn entries(
        &mut self,
        count: usize,
        depth: usize,
        mut each: impl FnMut(&'a str, Kind<'a>, &'a [u8]) -> Result<()>,
    ) -> Result<()> {
        if count > self.bytes.len() - self.position {
            return malformed("a map announces more entries than the body holds");
        }
        let mut keys = Vec::with_capacity(count);
        for _ in 0..count {
            let Kind::Str(key) = self.value(depth)? else {
                return malformed("map keys must be str");
            };
            keys.push(key);
            let start = self.position;
            let value = self.value(depth)?;
            each(key, value, &self.bytes[start..self.position])?;
        }
        keys.sort_unstable();
        if let Some(pair) = keys.windows(2).find(|pair| pair[0] == pair[1]) {
            return malformed(format!("map key {:?} appears twice", pair[0]));
        }
        Ok(())
    }

    fn value(&mut self, depth: usize) -> Result<Kind<'a>> {
        if depth > MAX_DEPTH {
            return malformed("values nested too deeply");
        }
        let marker = self.byte()?;
        let skip = |walker: &mut Self, count: usize| walker.take(count).map(|_| Kind::Other);
        match marker {
            0x00..=0x7f | 0xe0..=0xff | 0xc0 | 0xc2 | 0xc3 => Ok(Kind::Other),
            0x80..=0x8f => self.map(usize::from(marker & 0x0f), depth),
            0x90..=0x9f => self.array(usize::from(marker & 0x0f), depth),
            0xa0..=0xbf => self.text(usize::from(marker & 0x1f)),
            0xc1 => malformed("0xc1 is not a msgpack value"),
            0xc4 => self.length(1).and_then(|n| skip(self, n)),
            0xc5 => self.length(2).and_then(|n| skip(self, n)),
            0xc6 => self.length(4).and_then(|n| skip(self, n)),
            0xc7 => self.length(1).and_then(|n| self.extension(n)),
            0xc8 => self.length(2).and_then(|n| self.extension(n)),
            0xc9 => self.length(4).and_then(|n| self.extension(n)),
            0xca => skip(self, 4),
            0xcb => skip(self, 8),
            0xcc | 0xd0 => skip(self, 1),
            0xcd | 0xd1 => skip(self, 2),
            0xce | 0xd2 => skip(self, 4),
            0xcf | 0xd3 => skip(self, 8),
            0xd4 => self.extension(1),
            0xd5 => self.extension(2),
            0xd6 => self.extension(4),
            0xd7 => self.extension(8),
            0xd8 => self.extension(16),
            0xd9 => self.length(1).and_then(|n| self.text(n)),
            0xda => self.length(2).and_then(|n| self.text(n)),
            0xdb => self.length(4).and_then(|n| self.text(n)),
            0xdc => self.length(2).and_then(|n| self.array(n, depth)),
            0xdd => self.length(4).and_then(|n| self.array(n, depth)),
            0xde => self.length(2).and_then(|n| self.map(n, depth)),
            0xdf => self.length(4).and_then(|n| self.map(n, depth)),
        }
    }

    fn text(&mut self, length: usize) -> Result<Kind<'a>> {
        match std::str::from_utf8(self.take(length)?) {
            Ok(text) => Ok(Kind::Str(text)),
            Err(_) => malformed("a str is not UTF-8"),
        }
    }

    fn array(&mut self, count: usize, depth: usize) -> Result<Kind<'a>> {
        if count > self.bytes.len() - self.position {
            return malformed("an array announces more items than the body holds");
        }
        for _ in 0..count {
            self.value(depth + 1)?;
        }
        Ok(Kind::Other)
    }

    fn map(&mut self, count: usize, depth: usize) -> Result<Kind<'a>> {
        self.entries(count, depth + 1, |_, _, _| Ok(()))?;
        Ok(Kind::Other)
    }

    fn extension(&mut self, length: usize) -> Result<Kind<'a>> {
        let tag = self.byte()? as i8;
        let payload = self.take(length)?;
        if tag == NDARRAY_EXT {
            check_payload(payload).map_err(|error| Error::Decode(error.0))?;
        }
        Ok(Kind::Other)
    }
}

/// Reads one frame from a byte stream (SPEC.md 2.1): `None` at a clean end of stream.
///
/// # Errors
///
/// [`Error::TruncatedFrame`] when the stream ends inside a frame, [`Error::OversizedFrame`]
/// (without reading the body) when the prefix exceeds `max_frame`, [`Error::Io`] otherwise.
///
/// # Examples
///
/// ```
/// let stream = [0, 0, 0, 1, 0xc0];
/// let mut reader = &stream[..];
/// assert_eq!(rlbench::wire::read_frame(&mut reader, rlbench::wire::MAX_FRAME).unwrap(), Some(vec![0xc0]));
/// assert_eq!(rlbench::wire::read_frame(&mut reader, rlbench::wire::MAX_FRAME).unwrap(), None);
/// ```
pub fn read_frame<R: Read + ?Sized>(reader: &mut R, max_frame: usize) -> Result<Option<Vec<u8>>> {
    let mut header = [0u8; 4];
    let mut filled = 0;
    while filled < header.len() {
        match reader.read(&mut header[filled..]) {
            Ok(0) if filled == 0 => return Ok(None),
            Ok(0) => {
                return Err(Error::TruncatedFrame(format!(
                    "the stream ended after {filled} header bytes"
                )))
            }
            Ok(count) => filled += count,
            Err(error) if error.kind() == std::io::ErrorKind::Interrupted => {}
            Err(error) => return Err(error.into()),
        }
    }
    let length = u32::from_be_bytes(header) as usize;
    if length > max_frame {
        return Err(Error::OversizedFrame {
            length: length as u64,
            limit: max_frame,
        });
    }
    // Grown as bytes arrive, so a lying prefix costs no more memory than the bytes sent.
    let mut body = Vec::with_capacity(length.min(1 << 20));
    reader.take(length as u64).read_to_end(&mut body)?;
    if body.len() < length {
        return Err(Error::TruncatedFrame(format!(
            "the stream ended {} bytes before the end of a frame",
            length - body.len()
        )));
    }
    Ok(Some(body))
}

/// Writes one frame: header and body as one buffer.
///
/// # Errors
///
/// [`Error::Usage`] for a body above [`MAX_FRAME`]; [`Error::ConnectionClosed`] when the peer
/// has gone (EPIPE); [`Error::Io`] otherwise.
pub fn write_frame<W: Write + ?Sized>(writer: &mut W, body: &[u8]) -> Result<()> {
    if body.len() > MAX_FRAME {
        return Err(Error::Usage(format!(
            "a message of {} bytes exceeds the {MAX_FRAME}-byte frame limit",
            body.len()
        )));
    }
    let mut frame = Vec::with_capacity(4 + body.len());
    frame.extend_from_slice(&(body.len() as u32).to_be_bytes());
    frame.extend_from_slice(body);
    writer.write_all(&frame)?;
    writer.flush()?;
    Ok(())
}
