//! Sensor-network frames: header, payload and CRC, COBS-stuffed between
//! 0x00 delimiters. This layer knows addresses and sequence numbers but not
//! what the payload means (that is [`super::message`]).
//!
//! Unstuffed frame body, all multi-byte fields little-endian:
//!
//! ```text
//! offset  size  field
//!      0     1  destination address (0 host/gateway, 1..=254 node, 255 broadcast)
//!      1     1  source address
//!      2     2  sequence number (u16 LE); a reply echoes its request's
//!      4     1  message type
//!      5     n  payload, 0..=MAX_PAYLOAD bytes
//!    5+n     2  CRC-16/IBM-3740 (CCITT-FALSE) over bytes 0..5+n, LE
//! ```
//!
//! On the wire: `00 | COBS(body) | 00`. The leading delimiter ends any
//! garbage the receiver has buffered, so the frame after noise still gets
//! through; decoders ignore empty segments.

use crc::{CRC_16_IBM_3740, Crc};

use super::cobs::{self, CobsError};

/// The CRC used by every sensor-network frame: poly 0x1021, init 0xFFFF, no
/// reflection, no final XOR (check value 0x29B1 for "123456789").
pub const CRC16: Crc<u16> = Crc::<u16>::new(&CRC_16_IBM_3740);

/// The address of the host side (the gateway forwards to and from it).
pub const HOST_ADDRESS: u8 = 0;
/// The broadcast address; only triggers may be sent to it.
pub const BROADCAST_ADDRESS: u8 = 255;
/// The largest payload of one frame; it keeps a whole frame inside one radio
/// packet of the gateway.
pub const MAX_PAYLOAD: usize = 240;
/// Header bytes before the payload.
pub(crate) const HEADER_LEN: usize = 5;
/// CRC bytes after the payload.
pub(crate) const CRC_LEN: usize = 2;
/// The longest unstuffed body.
pub(crate) const MAX_BODY: usize = HEADER_LEN + MAX_PAYLOAD + CRC_LEN;
/// The longest stuffed body (without delimiters).
pub(crate) const MAX_STUFFED: usize = MAX_BODY + MAX_BODY / 254 + 1;

/// True for the addresses a node may have (set by its coding switches).
pub fn is_node_address(address: u8) -> bool {
    (1..=254).contains(&address)
}

/// One frame, either direction.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Frame {
    pub dst: u8,
    pub src: u8,
    pub seq: u16,
    pub kind: u8,
    pub payload: Vec<u8>,
}

/// Why a segment between delimiters is not a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    #[error("byte stuffing")]
    Cobs(#[from] CobsError),
    #[error("frame of {len} bytes is shorter than header and CRC")]
    TooShort { len: usize },
    #[error("frame longer than {max} bytes")]
    TooLong { max: usize },
    #[error("CRC mismatch: frame says 0x{received:04x}, bytes give 0x{computed:04x}")]
    Crc { received: u16, computed: u16 },
    #[error("payload of {len} bytes exceeds the maximum of {MAX_PAYLOAD}")]
    PayloadTooLong { len: usize },
}

impl Frame {
    /// The unstuffed body with its CRC.
    pub fn body(&self) -> Result<Vec<u8>, FrameError> {
        if self.payload.len() > MAX_PAYLOAD {
            return Err(FrameError::PayloadTooLong {
                len: self.payload.len(),
            });
        }
        let mut body = Vec::with_capacity(HEADER_LEN + self.payload.len() + CRC_LEN);
        body.push(self.dst);
        body.push(self.src);
        body.extend_from_slice(&self.seq.to_le_bytes());
        body.push(self.kind);
        body.extend_from_slice(&self.payload);
        let crc = CRC16.checksum(&body);
        body.extend_from_slice(&crc.to_le_bytes());
        Ok(body)
    }

    /// The bytes to put on the wire: `00 COBS(body) 00`.
    pub fn encode(&self) -> Result<Vec<u8>, FrameError> {
        let body = self.body()?;
        let mut wire = Vec::with_capacity(body.len() + body.len() / 254 + 3);
        wire.push(0);
        cobs::encode(&body, &mut wire);
        wire.push(0);
        Ok(wire)
    }

    /// Decodes one stuffed segment (the bytes between two delimiters).
    pub(crate) fn decode_stuffed(segment: &[u8]) -> Result<Frame, FrameError> {
        if segment.len() > MAX_STUFFED {
            return Err(FrameError::TooLong { max: MAX_STUFFED });
        }
        let body = cobs::decode(segment)?;
        Self::decode_body(&body)
    }

    /// Decodes an unstuffed body and checks its CRC.
    pub(crate) fn decode_body(body: &[u8]) -> Result<Frame, FrameError> {
        if body.len() < HEADER_LEN + CRC_LEN {
            return Err(FrameError::TooShort { len: body.len() });
        }
        if body.len() > MAX_BODY {
            return Err(FrameError::TooLong { max: MAX_BODY });
        }
        let (data, crc_bytes) = body.split_at(body.len() - CRC_LEN);
        let received = u16::from_le_bytes([crc_bytes[0], crc_bytes[1]]);
        let computed = CRC16.checksum(data);
        if received != computed {
            return Err(FrameError::Crc { received, computed });
        }
        Ok(Frame {
            dst: data[0],
            src: data[1],
            seq: u16::from_le_bytes([data[2], data[3]]),
            kind: data[4],
            payload: data[HEADER_LEN..].to_vec(),
        })
    }
}

/// Splits a byte stream into frames.
///
/// Feed it every byte received; it yields one result per non-empty segment
/// between delimiters. Garbage, truncated and corrupted frames come out as
/// errors (to be counted), never as frames, and an endless segment is cut
/// at [`MAX_STUFFED`] bytes so memory stays bounded.
#[derive(Debug, Default)]
pub struct FrameDecoder {
    segment: Vec<u8>,
    overflowed: bool,
}

impl FrameDecoder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds one byte; returns a result when it completed a segment.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte == 0 {
            if self.overflowed {
                self.overflowed = false;
                self.segment.clear();
                return Some(Err(FrameError::TooLong { max: MAX_STUFFED }));
            }
            if self.segment.is_empty() {
                return None;
            }
            let result = Frame::decode_stuffed(&self.segment);
            self.segment.clear();
            return Some(result);
        }
        if self.overflowed {
            return None;
        }
        if self.segment.len() >= MAX_STUFFED {
            self.overflowed = true;
            self.segment.clear();
            return None;
        }
        self.segment.push(byte);
        None
    }

    /// Feeds many bytes, collecting every completed result.
    pub fn push_all(&mut self, bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
        bytes.iter().filter_map(|&b| self.push(b)).collect()
    }

    /// Drops a partly received segment (after clearing the input).
    pub fn reset(&mut self) {
        self.segment.clear();
        self.overflowed = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn frame() -> Frame {
        Frame {
            dst: 7,
            src: 0,
            seq: 0x1234,
            kind: 0x11,
            payload: vec![0, 1, 2, 0, 0xff],
        }
    }

    #[test]
    fn crc_is_the_documented_one() {
        assert_eq!(CRC16.checksum(b"123456789"), 0x29b1);
    }

    #[test]
    fn encode_decode_and_crc_corruption() {
        let f = frame();
        let wire = f.encode().unwrap();
        assert_eq!(wire[0], 0);
        assert_eq!(*wire.last().unwrap(), 0);
        let mut d = FrameDecoder::new();
        let out = d.push_all(&wire);
        assert_eq!(out, vec![Ok(f.clone())]);

        // Flip one bit of the body: the CRC must catch it.
        let mut body = f.body().unwrap();
        body[5] ^= 0x04;
        assert!(matches!(
            Frame::decode_body(&body),
            Err(FrameError::Crc { .. })
        ));
    }

    #[test]
    fn garbage_between_frames_is_reported_then_skipped() {
        let f = frame();
        let mut stream = vec![0x13, 0x37, 0x42];
        stream.extend(f.encode().unwrap());
        stream.extend([0x55; 3]);
        stream.extend(f.encode().unwrap());
        let mut d = FrameDecoder::new();
        let out = d.push_all(&stream);
        let frames: Vec<_> = out.iter().filter_map(|r| r.as_ref().ok()).collect();
        assert_eq!(frames.len(), 2);
        assert_eq!(out.iter().filter(|r| r.is_err()).count(), 2);
    }

    #[test]
    fn endless_segment_is_cut() {
        let mut d = FrameDecoder::new();
        let out = d.push_all(&vec![0x01; 10 * MAX_STUFFED]);
        assert!(out.is_empty());
        assert_eq!(
            d.push(0),
            Some(Err(FrameError::TooLong { max: MAX_STUFFED }))
        );
        let out = d.push_all(&frame().encode().unwrap());
        assert_eq!(out, vec![Ok(frame())]);
    }

    #[test]
    fn over_long_payload_is_refused_on_encode() {
        let mut f = frame();
        f.payload = vec![1; MAX_PAYLOAD + 1];
        assert!(matches!(f.encode(), Err(FrameError::PayloadTooLong { .. })));
    }

    proptest! {
        #[test]
        fn frames_round_trip(dst in any::<u8>(), src in any::<u8>(), seq in any::<u16>(),
                             kind in any::<u8>(),
                             payload in proptest::collection::vec(any::<u8>(), 0..=MAX_PAYLOAD)) {
            let f = Frame { dst, src, seq, kind, payload };
            let mut d = FrameDecoder::new();
            prop_assert_eq!(d.push_all(&f.encode().unwrap()), vec![Ok(f)]);
        }

        #[test]
        fn decoder_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..1200)) {
            let mut d = FrameDecoder::new();
            let _ = d.push_all(&bytes);
        }

        #[test]
        fn any_single_byte_error_in_a_body_is_caught_by_the_crc(
            idx in any::<prop::sample::Index>(), xor in 1u8..=255) {
            // CRC-16 detects every burst of up to 16 bits, so this is a
            // guarantee, not a probability.
            let mut body = frame().body().unwrap();
            let i = idx.index(body.len());
            body[i] ^= xor;
            let caught = matches!(Frame::decode_body(&body), Err(FrameError::Crc { .. }));
            prop_assert!(caught);
        }
    }
}
