//! OpenIGTLink, the protocol 3D Slicer and PLUS receive poses by: the
//! 58-byte message header, the TRANSFORM body, and a TCP server that sends
//! every connected client each pose without ever waiting for one.
//!
//! A small own codec rather than a crate: a TRANSFORM is a fixed 58-byte
//! header and 48 bytes of body, checked by CRC-64/ECMA-182 (which the
//! workspace's `crc` crate has), and a server that must never block the
//! track needs its own queueing anyway.
//!
//! All fields are big-endian. Header: version u16, type (12 bytes, NUL
//! padded), device name (20 bytes), timestamp u64 (seconds in the upper 32
//! bits, the fraction of a second in the lower 32), body size u64, and the
//! CRC-64 of the body u64. A TRANSFORM body (version 1) is twelve f32: the
//! rotation's columns, then the translation, in millimetres.
//!
//! A 5-DoF pose has no roll: the field of a one-axis coil does not change
//! when it turns about its own axis. The transform sent is `R = Rz(φ)·Ry(θ)`
//! (model.md's `R_TX` with ρ = 0), so its third column is the TX normal
//! `n = (sinθ cosφ, sinθ sinφ, cosθ)` and its translation the TX centre;
//! its first two columns are one choice among all rotations about `n`.
//!
//! Protocol version 3 puts an extended header and metadata around the same
//! content (header version 2): a 12-byte extended header (its own size,
//! the metadata header's size, the metadata's size, a message id), the
//! content, then the metadata header (a count, and per entry the key's
//! size, the value's encoding as an IANA character-set number and the
//! value's size) and the keys and values; the CRC covers all of it. A
//! tracker's status goes there as `TransformStatus` (`OK` or `INVALID`).

pub mod server;

use crc::{CRC_64_ECMA_182, Crc};

/// The header's size in bytes.
pub const HEADER_BYTES: usize = 58;
/// A version-1 TRANSFORM body's size in bytes.
pub const TRANSFORM_BYTES: usize = 48;
/// The extended header of header version 2 (protocol version 3), bytes.
pub const EXTENDED_HEADER_BYTES: usize = 12;
/// The IANA number of US-ASCII, the encoding of every value sent here.
pub const US_ASCII: u16 = 3;

const CRC64: Crc<u64> = Crc::<u64>::new(&CRC_64_ECMA_182);

/// CRC-64/ECMA-182 of `bytes` (poly 0x42F0E1EBA9EA3693, init 0, not
/// reflected, no final XOR), as OpenIGTLink checks a body.
pub fn crc64(bytes: &[u8]) -> u64 {
    CRC64.checksum(bytes)
}

#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum IgtlError {
    #[error("a message needs {HEADER_BYTES} header bytes, got {0}")]
    ShortHeader(usize),
    #[error("the header says {expected} body bytes, got {got}")]
    BodySize { expected: u64, got: usize },
    #[error("the body's CRC-64 is {got:#018x}, the header says {expected:#018x}")]
    Crc { expected: u64, got: u64 },
    #[error("a TRANSFORM body has {TRANSFORM_BYTES} bytes, got {0}")]
    TransformSize(usize),
    #[error("the {field} field is not NUL-padded ASCII")]
    Text { field: &'static str },
    #[error("a version-2 body's extended header or metadata does not fit its {0} bytes")]
    Extended(usize),
}

/// A message header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Header {
    pub version: u16,
    pub kind: String,
    pub device: String,
    /// Seconds in the upper 32 bits, fraction in the lower 32.
    pub timestamp: u64,
    pub body_size: u64,
    pub crc: u64,
}

/// `t` seconds (since the Unix epoch) as the header's fixed-point timestamp.
pub fn timestamp_from_s(t: f64) -> u64 {
    let secs = t.floor();
    let frac = ((t - secs) * 4_294_967_296.0).round().min(4_294_967_295.0);
    ((secs as u64) << 32) | frac as u64
}

/// The header's timestamp in seconds.
pub fn timestamp_to_s(ts: u64) -> f64 {
    (ts >> 32) as f64 + (ts & 0xffff_ffff) as f64 / 4_294_967_296.0
}

fn put_text(out: &mut Vec<u8>, text: &str, width: usize) {
    let bytes = text.as_bytes();
    let n = bytes.len().min(width);
    out.extend_from_slice(&bytes[..n]);
    out.resize(out.len() + width - n, 0);
}

fn get_text(bytes: &[u8], field: &'static str) -> Result<String, IgtlError> {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    if !bytes[..end].is_ascii() || bytes[end..].iter().any(|&b| b != 0) {
        return Err(IgtlError::Text { field });
    }
    Ok(String::from_utf8_lossy(&bytes[..end]).into_owned())
}

/// A whole message: header and body, the CRC computed here.
pub fn encode(version: u16, kind: &str, device: &str, timestamp: u64, body: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(HEADER_BYTES + body.len());
    out.extend_from_slice(&version.to_be_bytes());
    put_text(&mut out, kind, 12);
    put_text(&mut out, device, 20);
    out.extend_from_slice(&timestamp.to_be_bytes());
    out.extend_from_slice(&(body.len() as u64).to_be_bytes());
    out.extend_from_slice(&crc64(body).to_be_bytes());
    out.extend_from_slice(body);
    out
}

/// A header-version-2 message (protocol version 3): the content with the
/// extended header before it and `metadata` (US-ASCII values) after it.
pub fn encode_v2(
    kind: &str,
    device: &str,
    timestamp: u64,
    message_id: u32,
    content: &[u8],
    metadata: &[(&str, &str)],
) -> Vec<u8> {
    let mut meta_header = Vec::with_capacity(2 + 8 * metadata.len());
    let mut meta_body = Vec::new();
    meta_header.extend_from_slice(&(metadata.len() as u16).to_be_bytes());
    for (key, value) in metadata {
        meta_header.extend_from_slice(&(key.len() as u16).to_be_bytes());
        meta_header.extend_from_slice(&US_ASCII.to_be_bytes());
        meta_header.extend_from_slice(&(value.len() as u32).to_be_bytes());
        meta_body.extend_from_slice(key.as_bytes());
        meta_body.extend_from_slice(value.as_bytes());
    }
    let mut body = Vec::with_capacity(
        EXTENDED_HEADER_BYTES + content.len() + meta_header.len() + meta_body.len(),
    );
    body.extend_from_slice(&(EXTENDED_HEADER_BYTES as u16).to_be_bytes());
    body.extend_from_slice(&(meta_header.len() as u16).to_be_bytes());
    body.extend_from_slice(&(meta_body.len() as u32).to_be_bytes());
    body.extend_from_slice(&message_id.to_be_bytes());
    body.extend_from_slice(content);
    body.extend_from_slice(&meta_header);
    body.extend_from_slice(&meta_body);
    encode(2, kind, device, timestamp, &body)
}

/// A message's metadata: (key, value) in order.
pub type Metadata = Vec<(String, String)>;

/// A version-2 body split: its content and its metadata.
pub fn split_v2(body: &[u8]) -> Result<(&[u8], Metadata), IgtlError> {
    let bad = || IgtlError::Extended(body.len());
    if body.len() < EXTENDED_HEADER_BYTES {
        return Err(bad());
    }
    let ext = usize::from(u16::from_be_bytes([body[0], body[1]]));
    let meta_header = usize::from(u16::from_be_bytes([body[2], body[3]]));
    let meta_body = u32::from_be_bytes([body[4], body[5], body[6], body[7]]) as usize;
    let meta = meta_header.checked_add(meta_body).ok_or_else(bad)?;
    if ext < EXTENDED_HEADER_BYTES || ext.checked_add(meta).is_none_or(|n| n > body.len()) {
        return Err(bad());
    }
    let content = &body[ext..body.len() - meta];
    let mut entries = Vec::new();
    if meta_header >= 2 {
        let m = &body[body.len() - meta..];
        let count = usize::from(u16::from_be_bytes([m[0], m[1]]));
        if 2 + 8 * count > meta_header {
            return Err(bad());
        }
        let mut at = meta_header;
        for i in 0..count {
            let e = &m[2 + 8 * i..2 + 8 * i + 8];
            let key_len = usize::from(u16::from_be_bytes([e[0], e[1]]));
            let value_len = u32::from_be_bytes([e[4], e[5], e[6], e[7]]) as usize;
            let end = at
                .checked_add(key_len)
                .and_then(|n| n.checked_add(value_len))
                .filter(|&n| n <= m.len())
                .ok_or_else(bad)?;
            let key = String::from_utf8_lossy(&m[at..at + key_len]).into_owned();
            let value = String::from_utf8_lossy(&m[at + key_len..end]).into_owned();
            entries.push((key, value));
            at = end;
        }
    }
    Ok((content, entries))
}

/// The header of a message.
pub fn decode_header(bytes: &[u8]) -> Result<Header, IgtlError> {
    if bytes.len() < HEADER_BYTES {
        return Err(IgtlError::ShortHeader(bytes.len()));
    }
    let u64_at = |i: usize| {
        let mut b = [0u8; 8];
        b.copy_from_slice(&bytes[i..i + 8]);
        u64::from_be_bytes(b)
    };
    Ok(Header {
        version: u16::from_be_bytes([bytes[0], bytes[1]]),
        kind: get_text(&bytes[2..14], "type")?,
        device: get_text(&bytes[14..34], "device name")?,
        timestamp: u64_at(34),
        body_size: u64_at(42),
        crc: u64_at(50),
    })
}

/// A whole message: its header and its body, the size and CRC checked.
pub fn decode(bytes: &[u8]) -> Result<(Header, &[u8]), IgtlError> {
    let header = decode_header(bytes)?;
    let body = &bytes[HEADER_BYTES..];
    if body.len() as u64 != header.body_size {
        return Err(IgtlError::BodySize {
            expected: header.body_size,
            got: body.len(),
        });
    }
    let got = crc64(body);
    if got != header.crc {
        return Err(IgtlError::Crc {
            expected: header.crc,
            got,
        });
    }
    Ok((header, body))
}

/// A rigid transform: rotation (row-major `r[row][col]`) and translation, mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub rotation: [[f64; 3]; 3],
    pub translation_mm: [f64; 3],
}

impl Transform {
    /// The transform of a 5-DoF pose: `R = Rz(φ)·Ry(θ)` for the normal
    /// `(sinθ cosφ, sinθ sinφ, cosθ)`, the position in metres.
    pub fn from_pose(position_m: [f64; 3], elevation_rad: f64, azimuth_rad: f64) -> Self {
        let (st, ct) = elevation_rad.sin_cos();
        let (sp, cp) = azimuth_rad.sin_cos();
        Self {
            rotation: [
                [cp * ct, -sp, cp * st],
                [sp * ct, cp, sp * st],
                [-st, 0.0, ct],
            ],
            translation_mm: position_m.map(|x| x * 1000.0),
        }
    }

    /// The third column: the TX normal.
    pub fn normal(&self) -> [f64; 3] {
        [
            self.rotation[0][2],
            self.rotation[1][2],
            self.rotation[2][2],
        ]
    }

    /// The version-1 TRANSFORM body: columns of R, then the translation.
    pub fn body(&self) -> [u8; TRANSFORM_BYTES] {
        let mut out = [0u8; TRANSFORM_BYTES];
        let values = (0..3)
            .flat_map(|c| (0..3).map(move |r| (r, c)))
            .map(|(r, c)| self.rotation[r][c])
            .chain(self.translation_mm);
        for (i, v) in values.enumerate() {
            out[4 * i..4 * i + 4].copy_from_slice(&(v as f32).to_be_bytes());
        }
        out
    }

    /// A TRANSFORM body back (f32 precision).
    pub fn from_body(body: &[u8]) -> Result<Self, IgtlError> {
        if body.len() != TRANSFORM_BYTES {
            return Err(IgtlError::TransformSize(body.len()));
        }
        let f = |i: usize| {
            f64::from(f32::from_be_bytes([
                body[4 * i],
                body[4 * i + 1],
                body[4 * i + 2],
                body[4 * i + 3],
            ]))
        };
        let mut rotation = [[0.0; 3]; 3];
        for c in 0..3 {
            for (r, row) in rotation.iter_mut().enumerate() {
                row[c] = f(3 * c + r);
            }
        }
        Ok(Self {
            rotation,
            translation_mm: [f(9), f(10), f(11)],
        })
    }

    /// A whole TRANSFORM message (version 1) for `device` at `t_s`.
    pub fn message(&self, device: &str, t_s: f64) -> Vec<u8> {
        encode(1, "TRANSFORM", device, timestamp_from_s(t_s), &self.body())
    }

    /// The same TRANSFORM in header version 2, with `metadata` (e.g.
    /// `TransformStatus`).
    pub fn message_v2(
        &self,
        device: &str,
        t_s: f64,
        message_id: u32,
        metadata: &[(&str, &str)],
    ) -> Vec<u8> {
        encode_v2(
            "TRANSFORM",
            device,
            timestamp_from_s(t_s),
            message_id,
            &self.body(),
            metadata,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc64_is_ecma_182() {
        // The catalogue's check value of CRC-64/ECMA-182 over "123456789".
        assert_eq!(crc64(b"123456789"), 0x6c40_df5f_0b49_7347);
        assert_eq!(crc64(b""), 0);
    }

    #[test]
    fn header_is_58_bytes_in_network_order() {
        let m = encode(1, "TRANSFORM", "TX", 0x0102_0304_0506_0708, &[1, 2, 3]);
        assert_eq!(m.len(), HEADER_BYTES + 3);
        assert_eq!(&m[0..2], &[0, 1]);
        assert_eq!(&m[2..11], b"TRANSFORM");
        assert!(m[11..14].iter().all(|&b| b == 0));
        assert_eq!(&m[14..16], b"TX");
        assert_eq!(&m[34..42], &[1, 2, 3, 4, 5, 6, 7, 8]);
        assert_eq!(&m[42..50], &3u64.to_be_bytes());
        assert_eq!(&m[50..58], &crc64(&[1, 2, 3]).to_be_bytes());
    }

    #[test]
    fn a_transform_round_trips_and_its_third_column_is_the_normal() {
        let (el, az) = (1.1, -2.3);
        let t = Transform::from_pose([1.25, 2.5, 0.75], el, az);
        let n = [el.sin() * az.cos(), el.sin() * az.sin(), el.cos()];
        for (a, b) in t.normal().iter().zip(&n) {
            assert!((a - b).abs() < 1e-15);
        }
        // R is a rotation: RᵀR = I.
        let r = t.rotation;
        for a in 0..3 {
            for b in 0..3 {
                let dot: f64 = (0..3).map(|k| r[k][a] * r[k][b]).sum();
                assert!((dot - f64::from(u8::from(a == b))).abs() < 1e-12);
            }
        }
        let msg = t.message("TX", 1_700_000_000.25);
        let (h, body) = decode(&msg).unwrap();
        assert_eq!(
            (h.version, h.kind.as_str(), h.device.as_str()),
            (1, "TRANSFORM", "TX")
        );
        assert!((timestamp_to_s(h.timestamp) - 1_700_000_000.25).abs() < 1e-9);
        let back = Transform::from_body(body).unwrap();
        for i in 0..3 {
            assert!((back.translation_mm[i] - t.translation_mm[i]).abs() < 1e-3);
            for j in 0..3 {
                assert!((back.rotation[i][j] - t.rotation[i][j]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn a_version_2_transform_carries_its_status_in_the_metadata() {
        let t = Transform::from_pose([1.0, -2.0, 0.5], 0.4, 2.0);
        let meta = [("TransformStatus", "OK"), ("Status", "partial")];
        let msg = t.message_v2("TX", 3.5, 17, &meta);
        let (h, body) = decode(&msg).unwrap();
        assert_eq!((h.version, h.kind.as_str()), (2, "TRANSFORM"));
        // 12 + 48 + (2 + 2·8) + the keys and values.
        assert_eq!(body.len(), 12 + 48 + 18 + 15 + 2 + 6 + 7);
        assert_eq!(&body[8..12], &17u32.to_be_bytes());
        let (content, got) = split_v2(body).unwrap();
        assert_eq!(content, &t.body()[..]);
        let want: Vec<(String, String)> = meta
            .iter()
            .map(|(k, v)| ((*k).to_owned(), (*v).to_owned()))
            .collect();
        assert_eq!(got, want);
        // Sizes that do not fit are refused, never read past the end.
        let mut bad = body.to_vec();
        bad[4..8].copy_from_slice(&u32::MAX.to_be_bytes());
        assert!(split_v2(&bad).is_err());
        assert!(split_v2(&body[..5]).is_err());
    }

    #[test]
    fn damage_is_refused() {
        let mut msg = Transform::from_pose([1.0, 2.0, 3.0], 0.5, 0.5).message("TX", 1.0);
        assert!(matches!(
            decode(&msg[..40]),
            Err(IgtlError::ShortHeader(40))
        ));
        assert!(matches!(
            decode(&msg[..70]),
            Err(IgtlError::BodySize { .. })
        ));
        let last = msg.len() - 1;
        msg[last] ^= 1;
        assert!(matches!(decode(&msg), Err(IgtlError::Crc { .. })));
        msg[20] = 0xff;
        assert!(matches!(decode(&msg), Err(IgtlError::Text { .. })));
    }
}
