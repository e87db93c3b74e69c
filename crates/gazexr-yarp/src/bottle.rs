//! YARP Bottles: the self-describing binary data format of YARP messages.
//!
//! A Bottle is a list of typed values. In binary each value is preceded
//! by a 32-bit little-endian type tag, except inside a list whose tag says
//! that every item has the same primitive type (then the items carry no
//! tag). A top-level Bottle starts with its own list tag and item count.
//! Strings and blobs are a 32-bit length and that many bytes. YARP 3.5
//! sends strings without a trailing NUL (and keeps one it receives as part
//! of the string), older YARP sent one: we write none and strip one on read.
//!
//! Decoding never trusts a length: each one is checked against what is
//! left of the message and against [`Limits`] before anything is allocated.

use std::io::Read;

use super::{Limits, Result, YarpError};

pub(crate) const TAG_INT8: i32 = 32;
pub(crate) const TAG_INT16: i32 = 64;
pub(crate) const TAG_INT32: i32 = 1;
pub(crate) const TAG_INT64: i32 = 1 + 16;
pub(crate) const TAG_VOCAB32: i32 = 1 + 8;
pub(crate) const TAG_FLOAT32: i32 = 128;
pub(crate) const TAG_FLOAT64: i32 = 2 + 8;
pub(crate) const TAG_STRING: i32 = 4;
pub(crate) const TAG_BLOB: i32 = 4 + 8;
pub(crate) const TAG_LIST: i32 = 256;
pub(crate) const TAG_DICT: i32 = 512;

const UNIT_MASK: i32 = TAG_INT8
    | TAG_INT16
    | TAG_INT32
    | TAG_INT64
    | TAG_FLOAT32
    | TAG_FLOAT64
    | TAG_VOCAB32
    | TAG_STRING
    | TAG_BLOB;

/// One value of a Bottle.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Int8(i8),
    Int16(i16),
    Int32(i32),
    Int64(i64),
    Float32(f32),
    Float64(f64),
    /// A short identifier (up to 4 ASCII characters packed little-endian).
    Vocab(u32),
    String(String),
    Blob(Vec<u8>),
    List(Vec<Value>),
}

/// Pack up to four ASCII characters as a YARP vocab (first char lowest).
pub const fn vocab(s: &str) -> u32 {
    let b = s.as_bytes();
    let mut v: u32 = 0;
    let mut i = 0;
    while i < b.len() && i < 4 {
        v |= (b[i] as u32) << (8 * i);
        i += 1;
    }
    v
}

/// The characters of a vocab, for messages and logs.
pub(crate) fn vocab_to_string(v: u32) -> String {
    v.to_le_bytes()
        .iter()
        .take_while(|&&c| c != 0)
        .map(|&c| if c.is_ascii_graphic() { c as char } else { '?' })
        .collect()
}

impl Value {
    pub fn str(s: &str) -> Value {
        Value::String(s.to_string())
    }

    pub fn vocab(s: &str) -> Value {
        Value::Vocab(vocab(s))
    }

    /// The value as a float, when it is any number.
    pub fn as_f64(&self) -> Option<f64> {
        match *self {
            Value::Int8(x) => Some(x as f64),
            Value::Int16(x) => Some(x as f64),
            Value::Int32(x) => Some(x as f64),
            Value::Int64(x) => Some(x as f64),
            Value::Float32(x) => Some(x as f64),
            Value::Float64(x) => Some(x),
            _ => None,
        }
    }

    /// The value as an integer, when it is an integer type.
    pub fn as_i64(&self) -> Option<i64> {
        match *self {
            Value::Int8(x) => Some(x as i64),
            Value::Int16(x) => Some(x as i64),
            Value::Int32(x) => Some(x as i64),
            Value::Int64(x) => Some(x),
            _ => None,
        }
    }

    /// The value as a vocab; YARP also accepts a 32-bit int there.
    pub(crate) fn as_vocab(&self) -> Option<u32> {
        match *self {
            Value::Vocab(v) => Some(v),
            Value::Int32(v) => Some(v as u32),
            _ => None,
        }
    }

    pub fn as_str(&self) -> Option<&str> {
        match self {
            Value::String(s) => Some(s),
            _ => None,
        }
    }

    pub fn as_list(&self) -> Option<&[Value]> {
        match self {
            Value::List(l) => Some(l),
            _ => None,
        }
    }

    fn tag(&self) -> i32 {
        match self {
            Value::Int8(_) => TAG_INT8,
            Value::Int16(_) => TAG_INT16,
            Value::Int32(_) => TAG_INT32,
            Value::Int64(_) => TAG_INT64,
            Value::Float32(_) => TAG_FLOAT32,
            Value::Float64(_) => TAG_FLOAT64,
            Value::Vocab(_) => TAG_VOCAB32,
            Value::String(_) => TAG_STRING,
            Value::Blob(_) => TAG_BLOB,
            Value::List(items) => TAG_LIST | list_speciality(items),
        }
    }
}

/// The item type shared by every item of a list, as YARP specialises
/// lists of one primitive type (lists of lists are never specialised).
fn list_speciality(items: &[Value]) -> i32 {
    let Some(first) = items.first() else {
        return 0;
    };
    let t = first.tag();
    if t & (TAG_LIST | TAG_DICT) != 0 {
        return 0;
    }
    if items.iter().all(|v| v.tag() == t) {
        t
    } else {
        0
    }
}

/// Text form close to YARP's own (`[vocab]`, quoted strings, nested lists).
pub fn to_text(items: &[Value]) -> String {
    let mut out = String::new();
    for (i, v) in items.iter().enumerate() {
        if i > 0 {
            out.push(' ');
        }
        match v {
            Value::Int8(x) => out.push_str(&x.to_string()),
            Value::Int16(x) => out.push_str(&x.to_string()),
            Value::Int32(x) => out.push_str(&x.to_string()),
            Value::Int64(x) => out.push_str(&x.to_string()),
            Value::Float32(x) => out.push_str(&format!("{x:?}")),
            Value::Float64(x) => out.push_str(&format!("{x:?}")),
            Value::Vocab(x) => {
                out.push('[');
                out.push_str(&vocab_to_string(*x));
                out.push(']');
            }
            Value::String(s) => out.push_str(&format!("{s:?}")),
            Value::Blob(b) => out.push_str(&format!("{{{} bytes}}", b.len())),
            Value::List(l) => {
                out.push('(');
                out.push_str(&to_text(l));
                out.push(')');
            }
        }
    }
    out
}

// ---------------------------------------------------------------- encoding

/// Encode a top-level Bottle (list tag, count, items).
pub fn encode(items: &[Value]) -> Vec<u8> {
    let mut out = Vec::new();
    encode_into(items, &mut out);
    out
}

/// Append a top-level Bottle to `out`.
pub(crate) fn encode_into(items: &[Value], out: &mut Vec<u8>) {
    let spec = list_speciality(items);
    out.extend_from_slice(&(TAG_LIST | spec).to_le_bytes());
    encode_list_body(items, spec, out);
}

fn encode_list_body(items: &[Value], spec: i32, out: &mut Vec<u8>) {
    out.extend_from_slice(&(items.len() as i32).to_le_bytes());
    for v in items {
        if spec == 0 {
            out.extend_from_slice(&v.tag().to_le_bytes());
        }
        encode_raw(v, out);
    }
}

fn encode_raw(v: &Value, out: &mut Vec<u8>) {
    match v {
        Value::Int8(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int16(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int32(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Int64(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Float32(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Float64(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::Vocab(x) => out.extend_from_slice(&x.to_le_bytes()),
        Value::String(s) => {
            out.extend_from_slice(&(s.len() as i32).to_le_bytes());
            out.extend_from_slice(s.as_bytes());
        }
        Value::Blob(b) => {
            out.extend_from_slice(&(b.len() as i32).to_le_bytes());
            out.extend_from_slice(b);
        }
        Value::List(items) => encode_list_body(items, list_speciality(items), out),
    }
}

// ---------------------------------------------------------------- decoding

/// Bytes to decode from, with a budget: no single length may exceed what
/// the budget still allows, so a lying length cannot make us allocate.
pub struct Source<R> {
    inner: R,
    budget: usize,
}

impl<'a> Source<&'a [u8]> {
    /// Decode from a complete message held in memory.
    pub(crate) fn from_slice(bytes: &'a [u8]) -> Self {
        Source {
            budget: bytes.len(),
            inner: bytes,
        }
    }

    /// What is left undecoded.
    pub fn rest(&self) -> &'a [u8] {
        self.inner
    }
}

impl<R: Read> Source<R> {
    /// Decode from a stream, reading at most `budget` bytes.
    pub(crate) fn from_reader(inner: R, budget: usize) -> Self {
        Source { inner, budget }
    }

    pub(crate) fn budget(&self) -> usize {
        self.budget
    }

    pub fn read_exact(&mut self, buf: &mut [u8]) -> Result<()> {
        if buf.len() > self.budget {
            return Err(YarpError::malformed(format!(
                "needs {} more bytes, only {} left in the message",
                buf.len(),
                self.budget
            )));
        }
        self.inner.read_exact(buf).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                YarpError::malformed("message ends early")
            } else {
                YarpError::io("peer", e)
            }
        })?;
        self.budget -= buf.len();
        Ok(())
    }

    pub fn bytes<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut b = [0u8; N];
        self.read_exact(&mut b)?;
        Ok(b)
    }

    pub fn i32(&mut self) -> Result<i32> {
        Ok(i32::from_le_bytes(self.bytes()?))
    }

    /// A length field: non-negative and within the remaining budget.
    pub fn length(&mut self, what: &'static str) -> Result<usize> {
        let n = self.i32()?;
        if n < 0 {
            return Err(YarpError::malformed(format!("negative {what} ({n})")));
        }
        let n = n as usize;
        if n > self.budget {
            return Err(YarpError::TooLarge {
                what,
                got: n as u64,
                limit: self.budget as u64,
            });
        }
        Ok(n)
    }

    /// `n` bytes into a fresh vector (n already bounded by the budget).
    pub fn vec(&mut self, n: usize) -> Result<Vec<u8>> {
        if n > self.budget {
            return Err(YarpError::malformed(format!(
                "needs {n} bytes, only {} left in the message",
                self.budget
            )));
        }
        // Grow with the bytes that actually arrive, so a lying length on a
        // stream costs no more memory than the peer really sends.
        let mut v = Vec::new();
        let got = (&mut self.inner)
            .take(n as u64)
            .read_to_end(&mut v)
            .map_err(|e| YarpError::io("peer", e))?;
        if got != n {
            return Err(YarpError::malformed("message ends early"));
        }
        self.budget -= n;
        Ok(v)
    }
}

/// Decode a top-level Bottle from the start of `bytes`; returns the items
/// and how many bytes they took.
pub fn decode(bytes: &[u8], limits: &Limits) -> Result<(Vec<Value>, usize)> {
    let mut src = Source::from_slice(bytes);
    let items = decode_from(&mut src, limits)?;
    Ok((items, bytes.len() - src.rest().len()))
}

/// Decode a top-level Bottle from a source.
pub(crate) fn decode_from<R: Read>(src: &mut Source<R>, limits: &Limits) -> Result<Vec<Value>> {
    let code = src.i32()?;
    if code & TAG_LIST == 0 {
        return Err(YarpError::malformed(format!(
            "a Bottle starts with a list tag, got {code}"
        )));
    }
    let mut items_budget = limits.max_list_items;
    decode_list_body(src, code & UNIT_MASK, limits, 0, &mut items_budget)
}

fn decode_list_body<R: Read>(
    src: &mut Source<R>,
    spec: i32,
    limits: &Limits,
    depth: usize,
    items_budget: &mut usize,
) -> Result<Vec<Value>> {
    if depth > limits.max_depth {
        return Err(YarpError::TooLarge {
            what: "list nesting",
            got: depth as u64,
            limit: limits.max_depth as u64,
        });
    }
    let n = src.i32()?;
    if n < 0 {
        return Err(YarpError::malformed(format!("negative list length {n}")));
    }
    let n = n as usize;
    if n > *items_budget {
        return Err(YarpError::TooLarge {
            what: "list items",
            got: n as u64,
            limit: *items_budget as u64,
        });
    }
    // Every item takes at least one byte, so a count beyond the bytes left
    // is a lie; checking it here keeps the allocation below honest.
    let min_item = if spec == 0 { 4 } else { 1 };
    if n.saturating_mul(min_item) > src.budget() {
        return Err(YarpError::malformed(format!(
            "list of {n} items cannot fit in the {} bytes left",
            src.budget()
        )));
    }
    *items_budget -= n;
    let mut items = Vec::with_capacity(n);
    for _ in 0..n {
        let tag = if spec == 0 { src.i32()? } else { spec };
        items.push(decode_raw(src, tag, limits, depth, items_budget)?);
    }
    Ok(items)
}

fn decode_raw<R: Read>(
    src: &mut Source<R>,
    tag: i32,
    limits: &Limits,
    depth: usize,
    items_budget: &mut usize,
) -> Result<Value> {
    if tag & TAG_LIST != 0 {
        let spec = tag & UNIT_MASK;
        return Ok(Value::List(decode_list_body(
            src,
            spec,
            limits,
            depth + 1,
            items_budget,
        )?));
    }
    Ok(match tag {
        TAG_INT8 => Value::Int8(i8::from_le_bytes(src.bytes()?)),
        TAG_INT16 => Value::Int16(i16::from_le_bytes(src.bytes()?)),
        TAG_INT32 => Value::Int32(i32::from_le_bytes(src.bytes()?)),
        TAG_INT64 => Value::Int64(i64::from_le_bytes(src.bytes()?)),
        TAG_FLOAT32 => Value::Float32(f32::from_le_bytes(src.bytes()?)),
        TAG_FLOAT64 => Value::Float64(f64::from_le_bytes(src.bytes()?)),
        TAG_VOCAB32 => Value::Vocab(u32::from_le_bytes(src.bytes()?)),
        TAG_STRING => {
            let n = src.length("string length")?;
            let mut b = src.vec(n)?;
            if b.last() == Some(&0) {
                b.pop();
            }
            Value::String(String::from_utf8_lossy(&b).into_owned())
        }
        TAG_BLOB => {
            let n = src.length("blob length")?;
            Value::Blob(src.vec(n)?)
        }
        other => {
            return Err(YarpError::malformed(format!(
                "unknown Bottle type tag {other}"
            )))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le(xs: &[i32]) -> Vec<u8> {
        xs.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn primes_match_yarps_documented_bytes() {
        // YARP's data_rep doc: "2 3 5 7 11 13 17 19" is [257] [8] 2 3 5 ...
        let items: Vec<Value> = [2, 3, 5, 7, 11, 13, 17, 19]
            .iter()
            .map(|&x| Value::Int32(x))
            .collect();
        let bytes = encode(&items);
        assert_eq!(bytes, le(&[257, 8, 2, 3, 5, 7, 11, 13, 17, 19]));
        let (back, used) = decode(&bytes, &Limits::default()).unwrap();
        assert_eq!(back, items);
        assert_eq!(used, bytes.len());
    }

    #[test]
    fn mixed_nested_lists_match_documented_layout() {
        // (91 92 93) (this is a "good list"), as YARP 3.5 sends it
        // (strings without the NUL of the older documentation).
        let items = vec![
            Value::List(vec![Value::Int32(91), Value::Int32(92), Value::Int32(93)]),
            Value::List(vec![
                Value::str("this"),
                Value::str("is"),
                Value::str("a"),
                Value::str("good list"),
            ]),
        ];
        let bytes = encode(&items);
        let mut want = le(&[256, 2, 257, 3, 91, 92, 93, 260, 4]);
        for s in ["this", "is", "a", "good list"] {
            want.extend_from_slice(&(s.len() as i32).to_le_bytes());
            want.extend_from_slice(s.as_bytes());
        }
        assert_eq!(bytes, want);
        assert_eq!(decode(&bytes, &Limits::default()).unwrap().0, items);
    }

    #[test]
    fn every_type_round_trips() {
        let items = vec![
            Value::Int8(-3),
            Value::Int16(-300),
            Value::Int32(-70000),
            Value::Int64(1 << 40),
            Value::Float32(1.5),
            Value::Float64(-2.25),
            Value::vocab("vmo"),
            Value::str("héllo"),
            Value::Blob(vec![0, 1, 2, 255]),
            Value::List(vec![]),
            Value::List(vec![Value::Float64(1.0), Value::Float64(2.0)]),
        ];
        let bytes = encode(&items);
        assert_eq!(decode(&bytes, &Limits::default()).unwrap().0, items);
    }

    #[test]
    fn reply_bytes_seen_from_yarp_3_5_decode() {
        // `get axes` answered by controlBoard_nws_yarp (captured on loopback).
        let mut b = le(&[256, 7, TAG_VOCAB32, vocab("is") as i32, TAG_STRING, 4]);
        b.extend_from_slice(b"axes");
        b.extend(le(&[
            TAG_INT32,
            6,
            TAG_VOCAB32,
            vocab("tsta") as i32,
            TAG_INT32,
            5,
        ]));
        b.extend(le(&[TAG_FLOAT64]));
        b.extend_from_slice(&1797111431.5f64.to_le_bytes());
        b.extend(le(&[TAG_VOCAB32, vocab("ok") as i32]));
        let (items, used) = decode(&b, &Limits::default()).unwrap();
        assert_eq!(used, b.len());
        assert_eq!(items[1], Value::str("axes"));
        assert_eq!(items[2], Value::Int32(6));
        assert_eq!(items[6], Value::vocab("ok"));
        // Older peers end strings with a NUL: it is not part of the string.
        let old = [le(&[256, 1, TAG_STRING, 3]), b"ab\0".to_vec()].concat();
        assert_eq!(
            decode(&old, &Limits::default()).unwrap().0,
            vec![Value::str("ab")]
        );
    }

    #[test]
    fn vocab_packs_first_char_lowest() {
        assert_eq!(
            vocab("get"),
            b'g' as u32 | (b'e' as u32) << 8 | (b't' as u32) << 16
        );
        assert_eq!(vocab_to_string(vocab("icmd")), "icmd");
    }

    #[test]
    fn lying_lengths_are_rejected_before_allocating() {
        // A list claiming 2^31-1 items in a 12-byte message.
        let bytes = le(&[256, i32::MAX, 1]);
        assert!(decode(&bytes, &Limits::default()).is_err());
        // A string claiming 1 GiB.
        let bytes = le(&[256, 1, TAG_STRING, 1 << 30]);
        let err = decode(&bytes, &Limits::default()).unwrap_err();
        assert!(matches!(err, YarpError::TooLarge { .. }), "{err}");
        // Negative lengths.
        assert!(decode(&le(&[256, -1]), &Limits::default()).is_err());
        assert!(decode(&le(&[256, 1, TAG_BLOB, -5]), &Limits::default()).is_err());
    }

    #[test]
    fn deep_nesting_is_bounded() {
        let mut bytes = le(&[256]);
        for _ in 0..100 {
            bytes.extend(le(&[1, 256]));
        }
        bytes.extend(le(&[0]));
        let err = decode(&bytes, &Limits::default()).unwrap_err();
        assert!(err.to_string().contains("nesting"), "{err}");
    }

    #[test]
    fn unknown_tags_and_truncation_are_errors() {
        assert!(decode(&le(&[256, 1, 3, 0]), &Limits::default()).is_err());
        let bytes = encode(&[Value::Float64(1.0), Value::str("x")]);
        for cut in 0..bytes.len() {
            assert!(
                decode(&bytes[..cut], &Limits::default()).is_err(),
                "cut {cut}"
            );
        }
    }
}
