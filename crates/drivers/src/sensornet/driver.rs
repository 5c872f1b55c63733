//! The host side of the sensor network: requests with timeouts and retries
//! over a lossy radio link.
//!
//! Lost frames, corrupted frames, garbage between frames, duplicated and
//! late replies and replies from the wrong node are normal operation here:
//! each is counted in [`LinkStats`] and skipped. Only a node that stays
//! silent through every retry, a node that answers with an error, or a
//! reply that fails validation becomes an error, and every error names the
//! node address and the request.
//!
//! How long a request keeps trying is a budget in time, not a count of
//! tries: a count is tuned to one loss rate, a time budget holds at any
//! (more tries where each is cheap). Each failed attempt is charged its
//! full reply timeout and the pause after it, whatever the wall clock
//! says, so that a replayed session (whose timeouts are instant) gives up
//! exactly where the recorded one did. The pause doubles from
//! [`SensorNetConfig::backoff`] up to the reply timeout: a node busy for a
//! moment (rebooting, a full radio queue) is asked less often.

use std::time::{Duration, Instant};

use super::frame::{BROADCAST_ADDRESS, Frame, FrameDecoder, HOST_ADDRESS, is_node_address};
use super::message::{
    Coil, DecodeError, DftLength, Identity, MAX_RAW_SAMPLES, NodeErrorCode, PathMode, PointResult,
    RawChunk, Reply, Request, Status,
};
use crate::transport::{Transport, TransportError};
use vocab::SensorAddress;

/// Timing and retry policy.
#[derive(Debug, Clone)]
pub struct SensorNetConfig {
    /// How long to wait for the reply to one attempt.
    pub timeout: Duration,
    /// How long one request may take, its attempts' timeouts and the pauses
    /// between them together, before the node counts as silent. At least
    /// one attempt is always made.
    pub budget: Duration,
    /// The first pause after a failed attempt; each further one doubles,
    /// up to `timeout`.
    pub backoff: Duration,
    /// How many times a broadcast trigger is sent (it cannot be
    /// acknowledged; repeats are harmless because triggers are idempotent).
    pub broadcast_repeats: u32,
}

impl Default for SensorNetConfig {
    fn default() -> Self {
        SensorNetConfig {
            timeout: Duration::from_millis(200),
            budget: Duration::from_secs(4),
            backoff: Duration::from_millis(5),
            broadcast_repeats: 2,
        }
    }
}

/// One node's share of the link: what the host sent it and what came back.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct NodeLinkStats {
    /// Requests (each counted once, however many attempts it took).
    pub requests: u64,
    /// Request frames sent: first attempts and retries.
    pub frames_sent: u64,
    /// Attempts beyond the first.
    pub retries: u64,
    /// Requests that got no reply within the budget.
    pub lost: u64,
}

impl NodeLinkStats {
    /// The fraction of request frames that drew a usable reply.
    pub fn success_rate(&self) -> f64 {
        if self.frames_sent == 0 {
            return 1.0;
        }
        (self.requests - self.lost) as f64 / self.frames_sent as f64
    }

    pub fn add(&mut self, o: &NodeLinkStats) {
        self.requests += o.requests;
        self.frames_sent += o.frames_sent;
        self.retries += o.retries;
        self.lost += o.lost;
    }

    /// What happened since `earlier` (a snapshot of the same counters).
    pub fn since(&self, earlier: &NodeLinkStats) -> NodeLinkStats {
        NodeLinkStats {
            requests: self.requests.saturating_sub(earlier.requests),
            frames_sent: self.frames_sent.saturating_sub(earlier.frames_sent),
            retries: self.retries.saturating_sub(earlier.retries),
            lost: self.lost.saturating_sub(earlier.lost),
        }
    }
}

/// Counters of everything the link absorbed without an error.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Per node address: requests, frames, retries, requests lost.
    pub nodes: std::collections::BTreeMap<u8, NodeLinkStats>,
    /// Requests sent (first attempts, unicast).
    pub requests: u64,
    /// Attempts beyond the first.
    pub retries: u64,
    /// Attempts whose wait ended without a matching reply.
    pub timeouts: u64,
    /// Broadcast frames sent.
    pub broadcasts: u64,
    /// Segments that failed the CRC.
    pub crc_errors: u64,
    /// Segments that were not frames at all (stuffing errors, too short,
    /// too long): garbage on the line.
    pub framing_errors: u64,
    /// Valid frames with an old sequence number: duplicates and late
    /// replies to earlier requests.
    pub stale_replies: u64,
    /// Valid frames with the right sequence number from another address.
    pub foreign_replies: u64,
    /// Valid frames not addressed to the host.
    pub not_for_host: u64,
    /// Valid, matching frames whose payload failed validation.
    pub malformed_replies: u64,
}

/// Why a sensor-network request failed.
#[derive(Debug, thiserror::Error)]
pub enum SensorNetError {
    #[error(transparent)]
    Transport(#[from] TransportError),

    #[error(
        "{device}: node {address} did not answer {request} ({attempts} attempts in {budget:?}, {timeout:?} each)"
    )]
    NoReply {
        device: String,
        address: u8,
        request: &'static str,
        attempts: u32,
        timeout: Duration,
        budget: Duration,
    },

    #[error("{device}: node {address} refused {request}: {code}")]
    Node {
        device: String,
        address: u8,
        request: &'static str,
        code: NodeErrorCode,
    },

    #[error("{device}: node {address} sent an invalid reply to {request}")]
    Decode {
        device: String,
        address: u8,
        request: &'static str,
        #[source]
        source: DecodeError,
    },

    #[error("{device}: node {address} answered {request} with an unexpected {got} reply")]
    UnexpectedReply {
        device: String,
        address: u8,
        request: &'static str,
        got: &'static str,
    },

    #[error("{device}: node {address}: {message}")]
    Protocol {
        device: String,
        address: u8,
        message: String,
    },

    #[error("{device}: {address} is not a node address (nodes are 1..=254)")]
    InvalidAddress { device: String, address: u8 },

    #[error("{device}: invalid argument for {request} to node {address}: {message}")]
    InvalidArgument {
        device: String,
        address: u8,
        request: &'static str,
        message: String,
    },
}

/// What reading a point's result gave.
#[derive(Debug, Clone, PartialEq)]
pub enum ResultPoll {
    Ready(PointResult),
    /// The node is still acquiring; ask again later.
    NotReady,
}

/// A whole raw acquisition of one coil, read in chunks.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawCapture {
    pub point: u32,
    pub coil: Coil,
    pub path: super::message::SignalPath,
    pub samples: Vec<i16>,
}

/// Requests answered by one reply variant carrying one value, with nothing
/// more to check: the method sends the request and takes the value out.
macro_rules! one_value_requests {
    ($(
        $(#[$doc:meta])*
        fn $name:ident($($arg:ident: $ty:ty),*) -> $out:ty = $req:expr => $reply:ident;
    )*) => {$(
        $(#[$doc])*
        pub fn $name(
            &mut self,
            address: impl Into<SensorAddress>,
            $($arg: $ty),*
        ) -> Result<$out, SensorNetError> {
            let address = address.into().0;
            let request = $req;
            match self.request(address, &request)? {
                Reply::$reply(v) => Ok(v),
                other => Err(self.unexpected(address, request.name(), &other)),
            }
        }
    )*};
}

/// The host-side driver of the gateway and the nodes behind it.
#[derive(Debug)]
pub struct SensorNetwork<T> {
    transport: T,
    config: SensorNetConfig,
    decoder: FrameDecoder,
    queued: std::collections::VecDeque<Frame>,
    seq: u16,
    stats: LinkStats,
}

impl<T: Transport> SensorNetwork<T> {
    pub fn new(transport: T, config: SensorNetConfig) -> Self {
        SensorNetwork {
            transport,
            config,
            decoder: FrameDecoder::new(),
            queued: Default::default(),
            seq: 0,
            stats: LinkStats::default(),
        }
    }

    pub fn config(&self) -> &SensorNetConfig {
        &self.config
    }

    pub fn stats(&self) -> &LinkStats {
        &self.stats
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }

    /// Asks a node who it is.
    pub fn identify(
        &mut self,
        address: impl Into<SensorAddress>,
    ) -> Result<Identity, SensorNetError> {
        let address = address.into().0;
        match self.request(address, &Request::Identify)? {
            Reply::Identity(id) if id.address == address => Ok(id),
            Reply::Identity(id) => Err(SensorNetError::Protocol {
                device: self.device(),
                address,
                message: format!(
                    "identity reply names address {} (coding switches and firmware disagree)",
                    id.address
                ),
            }),
            other => Err(self.unexpected(address, "identify", &other)),
        }
    }

    one_value_requests! {
        /// Reads a node's uptime and latest point (to detect a reboot).
        fn status() -> Status = Request::GetStatus => Status;
        fn mux_threshold() -> f32 = Request::GetMuxThreshold => MuxThreshold;
        fn dft_length() -> DftLength = Request::GetDftLength => DftLength;
        fn set_dft_length(length: DftLength) -> DftLength =
            Request::SetDftLength(length) => DftLength;
        fn path_mode() -> PathMode = Request::GetPathMode => PathMode;
        fn set_path_mode(mode: PathMode) -> PathMode = Request::SetPathMode(mode) => PathMode;
    }

    /// Sets the MUX threshold (fraction of full scale) and returns the value
    /// the node applied.
    pub fn set_mux_threshold(
        &mut self,
        address: impl Into<SensorAddress>,
        threshold: f32,
    ) -> Result<f32, SensorNetError> {
        let address = address.into().0;
        if !(threshold.is_finite() && (0.0..=1.0).contains(&threshold)) {
            return Err(SensorNetError::InvalidArgument {
                device: self.device(),
                address,
                request: "set mux threshold",
                message: format!("{threshold} is not a fraction of full scale in 0..=1"),
            });
        }
        match self.request(address, &Request::SetMuxThreshold(threshold))? {
            Reply::MuxThreshold(v) => Ok(v),
            other => Err(self.unexpected(address, "set mux threshold", &other)),
        }
    }

    /// Tells every node to sample for `point`. No node replies (a broadcast
    /// must not make the nodes collide on air); a node that missed it
    /// answers [`NodeErrorCode::NeverSampled`] to [`read_result`], and
    /// [`trigger_node`] then triggers it alone.
    ///
    /// [`read_result`]: Self::read_result
    /// [`trigger_node`]: Self::trigger_node
    pub fn trigger_all(&mut self, point: u32) -> Result<(), SensorNetError> {
        let seq = self.next_seq();
        let frame = Request::Trigger { point }.to_frame(BROADCAST_ADDRESS, HOST_ADDRESS, seq);
        let wire = self.encode(&frame, BROADCAST_ADDRESS)?;
        for _ in 0..self.config.broadcast_repeats.max(1) {
            self.transport.write_all(&wire)?;
            self.stats.broadcasts += 1;
        }
        Ok(())
    }

    /// Triggers one node for `point`, with acknowledgement and retries.
    pub fn trigger_node(
        &mut self,
        address: impl Into<SensorAddress>,
        point: u32,
    ) -> Result<(), SensorNetError> {
        let address = address.into().0;
        match self.request(address, &Request::Trigger { point })? {
            Reply::Triggered { point: p } if p == point => Ok(()),
            Reply::Triggered { point: p } => Err(SensorNetError::Protocol {
                device: self.device(),
                address,
                message: format!("trigger for point {point} acknowledged as point {p}"),
            }),
            other => Err(self.unexpected(address, "trigger", &other)),
        }
    }

    /// Reads a node's result for `point`.
    pub fn read_result(
        &mut self,
        address: impl Into<SensorAddress>,
        point: u32,
    ) -> Result<ResultPoll, SensorNetError> {
        let address = address.into().0;
        match self.request(address, &Request::ReadResult { point })? {
            Reply::Result(r) if r.point == point => Ok(ResultPoll::Ready(r)),
            Reply::NotReady { point: p } if p == point => Ok(ResultPoll::NotReady),
            Reply::Result(PointResult { point: p, .. }) | Reply::NotReady { point: p } => {
                // A result for another point would be a wrong value in the
                // capture: refuse it, never file it under this point.
                Err(SensorNetError::Protocol {
                    device: self.device(),
                    address,
                    message: format!("asked for point {point}, the reply is for point {p}"),
                })
            }
            other => Err(self.unexpected(address, "read result", &other)),
        }
    }

    /// Reads one chunk of raw samples of `coil` from the latest acquisition.
    pub fn read_raw(
        &mut self,
        address: impl Into<SensorAddress>,
        coil: Coil,
        offset: u16,
        count: u8,
    ) -> Result<RawChunk, SensorNetError> {
        let address = address.into().0;
        if !(1..=MAX_RAW_SAMPLES).contains(&count) {
            return Err(SensorNetError::InvalidArgument {
                device: self.device(),
                address,
                request: "read raw samples",
                message: format!("count {count} is not in 1..={MAX_RAW_SAMPLES}"),
            });
        }
        match self.request(
            address,
            &Request::ReadRaw {
                coil,
                offset,
                count,
            },
        )? {
            Reply::Raw(c) if c.coil == coil && c.offset == offset => Ok(c),
            Reply::Raw(c) => Err(SensorNetError::Protocol {
                device: self.device(),
                address,
                message: format!(
                    "asked for coil {coil:?} at offset {offset}, got coil {:?} at offset {}",
                    c.coil, c.offset
                ),
            }),
            other => Err(self.unexpected(address, "read raw samples", &other)),
        }
    }

    /// Reads the whole latest acquisition of `coil`, chunk by chunk. Every
    /// chunk must come from the same point and path, or the read fails
    /// (the node sampled again in between).
    pub fn read_raw_all(
        &mut self,
        address: impl Into<SensorAddress>,
        coil: Coil,
    ) -> Result<RawCapture, SensorNetError> {
        let address = address.into().0;
        let first = self.read_raw(address, coil, 0, MAX_RAW_SAMPLES)?;
        let total = first.total.samples();
        let (point, path) = (first.point, first.path);
        let mut samples = first.samples;
        while samples.len() < usize::from(total) {
            let offset = samples.len() as u16;
            let count = (total - offset).min(u16::from(MAX_RAW_SAMPLES)) as u8;
            let c = self.read_raw(address, coil, offset, count)?;
            if c.point != point || c.path != path || c.total.samples() != total {
                return Err(SensorNetError::Protocol {
                    device: self.device(),
                    address,
                    message: format!(
                        "raw samples changed acquisition while being read (point {point} -> {})",
                        c.point
                    ),
                });
            }
            if c.samples.is_empty() {
                return Err(SensorNetError::Protocol {
                    device: self.device(),
                    address,
                    message: "empty raw chunk".into(),
                });
            }
            samples.extend_from_slice(&c.samples);
        }
        samples.truncate(usize::from(total));
        Ok(RawCapture {
            point,
            coil,
            path,
            samples,
        })
    }

    /// Sends `request` to one node and returns its reply, retrying lost
    /// exchanges. A node error reply becomes [`SensorNetError::Node`].
    ///
    /// Every attempt reuses the request's sequence number, so a late reply
    /// to an earlier attempt answers it just as well (all requests are
    /// idempotent), and any reply to an older request is stale.
    pub fn request(
        &mut self,
        address: impl Into<SensorAddress>,
        request: &Request,
    ) -> Result<Reply, SensorNetError> {
        let address = address.into().0;
        let name = request.name();
        if !is_node_address(address) {
            return Err(SensorNetError::InvalidAddress {
                device: self.device(),
                address,
            });
        }
        let seq = self.next_seq();
        let frame = request.to_frame(address, HOST_ADDRESS, seq);
        let wire = self.encode(&frame, address)?;
        self.stats.requests += 1;
        self.stats.nodes.entry(address).or_default().requests += 1;
        let mut last_decode_error = None;
        let (timeout, budget) = (self.config.timeout, self.config.budget);
        let mut charged = Duration::ZERO;
        let mut pause = self.config.backoff.min(timeout);
        let mut attempts = 0u32;
        loop {
            if attempts > 0 {
                // Charged, not measured: see the module's doc.
                if charged + pause + timeout > budget {
                    break;
                }
                charged += pause;
                std::thread::sleep(pause);
                pause = (pause * 2).min(timeout);
                self.stats.retries += 1;
                self.stats.nodes.entry(address).or_default().retries += 1;
            }
            attempts += 1;
            charged += timeout;
            self.stats.nodes.entry(address).or_default().frames_sent += 1;
            self.transport.write_all(&wire)?;
            let deadline = Instant::now() + self.config.timeout;
            loop {
                let Some(reply) = self.next_frame(deadline)? else {
                    self.stats.timeouts += 1;
                    break;
                };
                if reply.dst != HOST_ADDRESS {
                    self.stats.not_for_host += 1;
                    continue;
                }
                if reply.seq != seq {
                    self.stats.stale_replies += 1;
                    continue;
                }
                if reply.src != address {
                    self.stats.foreign_replies += 1;
                    continue;
                }
                match reply.reply() {
                    Ok(Reply::Error {
                        request: kind,
                        code,
                    }) if kind == request.kind() => {
                        return Err(SensorNetError::Node {
                            device: self.device(),
                            address,
                            request: name,
                            code,
                        });
                    }
                    Ok(Reply::Error { request: kind, .. }) => {
                        return Err(SensorNetError::Protocol {
                            device: self.device(),
                            address,
                            message: format!(
                                "error reply to {name} names request type 0x{kind:02x}"
                            ),
                        });
                    }
                    Ok(r) => return Ok(r),
                    Err(e) => {
                        // A frame that passed the CRC but not validation is
                        // most likely a firmware fault; ask again, and report
                        // it if it persists rather than a mere timeout.
                        self.stats.malformed_replies += 1;
                        last_decode_error = Some(e);
                        break;
                    }
                }
            }
        }
        let device = self.device();
        self.stats.nodes.entry(address).or_default().lost += 1;
        Err(match last_decode_error {
            Some(source) => SensorNetError::Decode {
                device,
                address,
                request: name,
                source,
            },
            None => SensorNetError::NoReply {
                device,
                address,
                request: name,
                attempts,
                timeout,
                budget,
            },
        })
    }

    /// The next valid frame before `deadline`, or `None` when the wait is
    /// over. Invalid segments are counted and skipped.
    fn next_frame(&mut self, deadline: Instant) -> Result<Option<Frame>, SensorNetError> {
        let mut buf = [0u8; 256];
        loop {
            if let Some(f) = self.queued.pop_front() {
                return Ok(Some(f));
            }
            // Always one read, even with no time left: what has already
            // arrived (or what a replay holds) must not depend on speed.
            let remaining = deadline.saturating_duration_since(Instant::now());
            let n = match self.transport.read(&mut buf, remaining) {
                Ok(n) => n,
                Err(e) if e.is_timeout() => return Ok(None),
                Err(e) => return Err(e.into()),
            };
            for &b in &buf[..n] {
                match self.decoder.push(b) {
                    None => {}
                    Some(Ok(f)) => self.queued.push_back(f),
                    Some(Err(super::frame::FrameError::Crc { .. })) => self.stats.crc_errors += 1,
                    Some(Err(_)) => self.stats.framing_errors += 1,
                }
            }
        }
    }

    fn next_seq(&mut self) -> u16 {
        self.seq = self.seq.wrapping_add(1);
        self.seq
    }

    fn encode(&self, frame: &Frame, address: u8) -> Result<Vec<u8>, SensorNetError> {
        frame.encode().map_err(|e| SensorNetError::Protocol {
            device: self.device(),
            address,
            message: format!("cannot encode request: {e}"),
        })
    }

    fn device(&self) -> String {
        self.transport.name().to_owned()
    }

    fn unexpected(&self, address: u8, request: &'static str, got: &Reply) -> SensorNetError {
        SensorNetError::UnexpectedReply {
            device: self.device(),
            address,
            request,
            got: got.name(),
        }
    }
}
