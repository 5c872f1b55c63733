//! The sensor network: host ↔ 433 MHz radio gateway ↔ sensor nodes.
//!
//! Three layers, each public so that the device side (the gateway and node
//! emulators in `fixtures`) reuses exactly the codec the host uses:
//!
//! - [`cobs`]: byte stuffing, so 0x00 can delimit frames;
//! - [`frame`]: addresses, sequence number, type, payload and CRC-16;
//!   [`FrameDecoder`] splits a byte stream into frames;
//! - [`message`]: the typed requests and replies with validation.
//!
//! [`SensorNetwork`] is the host driver: retries, timeouts and the matching
//! of replies by sequence number and source address. The wire format is
//! documented with examples in `docs/protocols.md`.

pub mod cobs;
mod driver;
pub mod frame;
pub mod message;

pub use driver::{
    LinkStats, NodeLinkStats, RawCapture, ResultPoll, SensorNetConfig, SensorNetError,
    SensorNetwork,
};
pub use frame::{
    BROADCAST_ADDRESS, CRC16, Frame, FrameDecoder, FrameError, HOST_ADDRESS, MAX_PAYLOAD,
    is_node_address,
};
pub use message::{
    Coil, CoilResult, DecodeError, DftLength, Identity, NodeErrorCode, PathMode, PointResult,
    RawChunk, Reply, Request, SensorAddress, SignalPath, Status,
};

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::{MemoryTransport, Transport};
    use std::thread;
    use std::time::Duration;

    /// What a scripted node does with one request frame: the raw bytes to
    /// send back (possibly several frames, garbage, nothing).
    type Script = Box<dyn FnMut(usize, &Frame) -> Vec<u8> + Send>;

    /// Runs a tiny device on the other end of a memory pipe until the host
    /// end is dropped. `script` sees every request frame with its index.
    fn device(mut end: MemoryTransport, mut script: Script) -> thread::JoinHandle<()> {
        thread::spawn(move || {
            let mut dec = FrameDecoder::new();
            let mut buf = [0u8; 512];
            let mut index = 0;
            loop {
                let n = match end.read(&mut buf, Duration::from_millis(20)) {
                    Ok(n) => n,
                    Err(e) if e.is_timeout() => continue,
                    Err(_) => return,
                };
                for r in dec.push_all(&buf[..n]) {
                    let Ok(f) = r else { continue };
                    let out = script(index, &f);
                    index += 1;
                    if !out.is_empty() && end.write_all(&out).is_err() {
                        return;
                    }
                }
            }
        })
    }

    fn reply_bytes(req: &Frame, src: u8, reply: &Reply) -> Vec<u8> {
        reply
            .to_frame(req.src, src, req.seq)
            .unwrap()
            .encode()
            .unwrap()
    }

    /// A driver whose budget holds `retries` retries after the first
    /// attempt (60 ms each, no pauses).
    fn net(end: MemoryTransport, retries: u32) -> SensorNetwork<MemoryTransport> {
        SensorNetwork::new(
            end,
            SensorNetConfig {
                timeout: Duration::from_millis(60),
                budget: Duration::from_millis(60 * u64::from(retries + 1)),
                backoff: Duration::ZERO,
                broadcast_repeats: 1,
            },
        )
    }

    fn sample_result(point: u32) -> PointResult {
        PointResult {
            point,
            dft_length: DftLength::N2048,
            coils: [
                CoilResult {
                    re: 0.1,
                    im: 0.2,
                    path: SignalPath::Amp,
                    saturated: false,
                    peak: 900,
                },
                CoilResult {
                    re: -0.3,
                    im: 0.0,
                    path: SignalPath::At,
                    saturated: false,
                    peak: 40,
                },
                CoilResult {
                    re: 1.0,
                    im: -1.0,
                    path: SignalPath::Amp,
                    saturated: true,
                    peak: 2048,
                },
            ],
        }
    }

    /// Pins the wire format to the examples in `docs/protocols.md`.
    #[test]
    fn wire_format_matches_the_documented_examples() {
        use crate::transport::to_hex;
        let f = Request::Identify.to_frame(7, 0, 1);
        assert_eq!(to_hex(&f.body().unwrap()), "0700010001c951");
        assert_eq!(to_hex(&f.encode().unwrap()), "00020702010401c95100");
        let r = Reply::NotReady { point: 42 }.to_frame(0, 7, 11).unwrap();
        assert_eq!(to_hex(&r.encode().unwrap()), "000103070b03922a010103a9a900");
    }

    #[test]
    fn identify_through_garbage_crc_errors_and_duplicates() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(
            dev,
            Box::new(|_, f| {
                let good = reply_bytes(
                    f,
                    f.dst,
                    &Reply::Identity(Identity {
                        address: f.dst,
                        firmware: "node-fw 1.2.3".into(),
                    }),
                );
                let mut corrupted = good.clone();
                corrupted[4] ^= 0x10;
                let mut out = vec![0x42, 0x17, 0x99];
                out.extend(corrupted);
                out.extend([0xde, 0xad]);
                out.extend(&good);
                out.extend(&good);
                out
            }),
        );
        let mut n = net(host, 2);
        let id = n.identify(7).unwrap();
        assert_eq!(id.firmware, "node-fw 1.2.3");
        assert_eq!(id.address, 7);
        // The duplicate of the first reply is stale for the second request.
        let id = n.identify(8).unwrap();
        assert_eq!(id.address, 8);
        let s = n.stats().clone();
        assert_eq!(s.retries, 0);
        assert!(s.crc_errors >= 1, "{s:?}");
        assert!(s.framing_errors >= 1, "{s:?}");
        assert_eq!(s.stale_replies, 1, "{s:?}");
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn lost_frames_are_retried_and_late_replies_discarded() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(
            dev,
            Box::new(|i, f| {
                // Drop the first two attempts of every request.
                if i % 3 < 2 {
                    return Vec::new();
                }
                match f.request().unwrap() {
                    Request::ReadResult { point } => {
                        reply_bytes(f, f.dst, &Reply::Result(sample_result(point)))
                    }
                    _ => Vec::new(),
                }
            }),
        );
        let mut n = net(host, 3);
        let ResultPoll::Ready(r) = n.read_result(3, 11).unwrap() else {
            panic!("not ready")
        };
        assert_eq!(r, sample_result(11));
        assert_eq!(n.stats().retries, 2);
        assert_eq!(n.stats().timeouts, 2);
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn the_budget_is_time_with_doubling_pauses_and_each_node_is_counted() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(dev, Box::new(|_, _| Vec::new()));
        let mut n = SensorNetwork::new(
            host,
            SensorNetConfig {
                timeout: Duration::from_millis(60),
                budget: Duration::from_millis(400),
                backoff: Duration::from_millis(10),
                broadcast_repeats: 1,
            },
        );
        // 60, +10+60, +20+60, +40+60 = 310 ms; one more (+60+60) would
        // pass 400.
        let started = std::time::Instant::now();
        let err = n.status(7).unwrap_err();
        let SensorNetError::NoReply { attempts, .. } = err else {
            panic!("unexpected {err:?}")
        };
        assert_eq!(attempts, 4);
        assert!(started.elapsed() >= Duration::from_millis(310));
        let node = n.stats().nodes[&7];
        assert_eq!(
            node,
            NodeLinkStats {
                requests: 1,
                frames_sent: 4,
                retries: 3,
                lost: 1
            }
        );
        assert_eq!(node.success_rate(), 0.0);
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn silent_node_is_an_error_naming_its_address_after_the_retries() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(dev, Box::new(|_, _| Vec::new()));
        let mut n = net(host, 2);
        let err = n.mux_threshold(42).unwrap_err();
        match &err {
            SensorNetError::NoReply {
                address, attempts, ..
            } => {
                assert_eq!((*address, *attempts), (42, 3));
            }
            other => panic!("unexpected {other:?}"),
        }
        assert!(err.to_string().contains("node 42"), "{err}");
        assert_eq!(n.stats().timeouts, 3);
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn replies_from_the_wrong_address_are_not_accepted() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(
            dev,
            Box::new(|_, f| reply_bytes(f, f.dst.wrapping_add(1), &Reply::MuxThreshold(0.5))),
        );
        let mut n = net(host, 1);
        let err = n.mux_threshold(5).unwrap_err();
        assert!(
            matches!(err, SensorNetError::NoReply { address: 5, .. }),
            "{err}"
        );
        assert_eq!(n.stats().foreign_replies, 2);
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn node_errors_not_ready_and_invalid_values() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let h = device(
            dev,
            Box::new(|_, f| match f.request() {
                Ok(Request::ReadResult { point: 1 }) => {
                    reply_bytes(f, f.dst, &Reply::NotReady { point: 1 })
                }
                Ok(Request::ReadResult { point: 2 }) => reply_bytes(
                    f,
                    f.dst,
                    &Reply::Error {
                        request: f.kind,
                        code: NodeErrorCode::NeverSampled,
                    },
                ),
                Ok(Request::ReadResult { point }) => {
                    reply_bytes(f, f.dst, &Reply::Result(sample_result(point + 1)))
                }
                Ok(Request::GetDftLength) => {
                    // 1000 is not an allowed length: hand-made payload.
                    Frame {
                        dst: f.src,
                        src: f.dst,
                        seq: f.seq,
                        kind: message::kind::DFT_LENGTH,
                        payload: 1000u16.to_le_bytes().to_vec(),
                    }
                    .encode()
                    .unwrap()
                }
                Ok(Request::GetPathMode) => reply_bytes(f, f.dst, &Reply::MuxThreshold(0.2)),
                Ok(_) => Vec::new(),
                Err(e) => reply_bytes(
                    f,
                    f.dst,
                    &Reply::Error {
                        request: f.kind,
                        code: e.node_code(),
                    },
                ),
            }),
        );
        let mut n = net(host, 1);
        assert_eq!(n.read_result(4, 1).unwrap(), ResultPoll::NotReady);
        let err = n.read_result(4, 2).unwrap_err();
        assert!(
            matches!(
                err,
                SensorNetError::Node {
                    address: 4,
                    code: NodeErrorCode::NeverSampled,
                    ..
                }
            ),
            "{err}"
        );
        let err = n.read_result(4, 3).unwrap_err();
        assert!(matches!(err, SensorNetError::Protocol { .. }), "{err}");
        let err = n.dft_length(4).unwrap_err();
        assert!(
            matches!(err, SensorNetError::Decode { address: 4, .. }),
            "{err}"
        );
        assert_eq!(n.stats().malformed_replies, 2);
        let err = n.path_mode(4).unwrap_err();
        assert!(
            matches!(err, SensorNetError::UnexpectedReply { .. }),
            "{err}"
        );
        // Arguments are checked before anything is sent.
        assert!(matches!(
            n.set_mux_threshold(4, f32::NAN),
            Err(SensorNetError::InvalidArgument { .. })
        ));
        assert!(matches!(
            n.identify(0),
            Err(SensorNetError::InvalidAddress { .. })
        ));
        assert!(matches!(
            n.identify(255),
            Err(SensorNetError::InvalidAddress { .. })
        ));
        drop(n);
        h.join().unwrap();
    }

    #[test]
    fn broadcast_trigger_gets_no_reply_and_raw_reads_are_chunked() {
        let (host, dev) = MemoryTransport::pair("gateway", "dev");
        let samples: Vec<i16> = (0..1024).map(|i| (i % 4000 - 2000) as i16).collect();
        let h = device(
            dev,
            Box::new(move |_, f| {
                if f.dst == BROADCAST_ADDRESS {
                    assert_eq!(f.request().unwrap(), Request::Trigger { point: 9 });
                    return Vec::new();
                }
                match f.request().unwrap() {
                    Request::ReadRaw {
                        coil,
                        offset,
                        count,
                    } => {
                        let start = usize::from(offset);
                        let end = (start + usize::from(count)).min(samples.len());
                        reply_bytes(
                            f,
                            f.dst,
                            &Reply::Raw(RawChunk {
                                point: 9,
                                coil,
                                path: SignalPath::At,
                                offset,
                                total: DftLength::N1024,
                                samples: samples[start..end].to_vec(),
                            }),
                        )
                    }
                    Request::Trigger { point } => {
                        reply_bytes(f, f.dst, &Reply::Triggered { point })
                    }
                    _ => Vec::new(),
                }
            }),
        );
        let mut n = net(host, 1);
        n.trigger_all(9).unwrap();
        n.trigger_node(6, 9).unwrap();
        let raw = n.read_raw_all(6, Coil::Y).unwrap();
        assert_eq!(raw.samples.len(), 1024);
        assert_eq!(raw.samples[1000], -1000);
        assert_eq!(raw.path, SignalPath::At);
        assert_eq!(n.stats().broadcasts, 1);
        drop(n);
        h.join().unwrap();
    }
}
