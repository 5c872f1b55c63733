//! The OpenIGTLink server: clients connect over TCP, and every published
//! message goes to each of them through a short queue of its own, written
//! by the client's own thread. A client that reads slowly loses messages
//! (counted) instead of holding up the track: publishing never waits on a
//! socket.
//!
//! A client speaks protocol version 3 once it has sent a message of header
//! version 2 or more (a version-3 client such as 3D Slicer announces itself
//! that way); from then on it gets the version-2 form of each published
//! message (with its metadata), before that the version-1 form. Whatever
//! else a client sends is read and dropped.

use crate::{HEADER_BYTES, decode_header};
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Messages a client may have waiting before newer ones are dropped.
pub const QUEUE: usize = 8;

/// The largest message body read from a client; a larger one ends the
/// connection (this server expects no data from its clients).
const MAX_CLIENT_BODY: u64 = 1 << 20;

#[derive(Debug)]
struct Client {
    queue: SyncSender<Arc<Vec<u8>>>,
    v3: Arc<AtomicBool>,
}

#[derive(Debug)]
struct Shared {
    clients: Mutex<Vec<Client>>,
    dropped: AtomicU64,
    stop: AtomicBool,
}

/// A running server; dropping it stops accepting.
#[derive(Debug)]
pub struct Server {
    address: SocketAddr,
    shared: Arc<Shared>,
}

/// Reads what a client sends, to learn its version; ends at its first
/// error or when the connection closes. Any bytes at all are a client's
/// to send: none stops the server or another client.
fn read_client(mut stream: impl Read, v3: &AtomicBool) {
    let mut header = [0u8; HEADER_BYTES];
    let mut sink = vec![0u8; 4096];
    loop {
        if stream.read_exact(&mut header).is_err() {
            return;
        }
        let Ok(h) = decode_header(&header) else {
            return;
        };
        if h.body_size > MAX_CLIENT_BODY {
            return;
        }
        if h.version >= 2 {
            v3.store(true, Ordering::Relaxed);
        }
        let mut left = h.body_size as usize;
        while left > 0 {
            let n = left.min(sink.len());
            if stream.read_exact(&mut sink[..n]).is_err() {
                return;
            }
            left -= n;
        }
    }
}

fn serve_client(mut stream: TcpStream, queue: Receiver<Arc<Vec<u8>>>) {
    let _ = stream.set_nodelay(true);
    while let Ok(message) = queue.recv() {
        if stream.write_all(&message).is_err() {
            return;
        }
    }
}

impl Server {
    /// Listen on `address` (port 0: any free port).
    pub fn bind(address: &str) -> std::io::Result<Self> {
        let listener = TcpListener::bind(address)?;
        listener.set_nonblocking(true)?;
        let address = listener.local_addr()?;
        let shared = Arc::new(Shared {
            clients: Mutex::new(Vec::new()),
            dropped: AtomicU64::new(0),
            stop: AtomicBool::new(false),
        });
        let s = Arc::clone(&shared);
        std::thread::spawn(move || {
            while !s.stop.load(Ordering::Relaxed) {
                match listener.accept() {
                    Ok((stream, _)) => {
                        let _ = stream.set_nonblocking(false);
                        let (tx, rx) = sync_channel(QUEUE);
                        let v3 = Arc::new(AtomicBool::new(false));
                        if let Ok(reader) = stream.try_clone() {
                            let v3 = Arc::clone(&v3);
                            std::thread::spawn(move || read_client(reader, &v3));
                        }
                        if let Ok(mut c) = s.clients.lock() {
                            c.push(Client { queue: tx, v3 });
                        }
                        std::thread::spawn(move || serve_client(stream, rx));
                    }
                    Err(_) => std::thread::sleep(Duration::from_millis(5)),
                }
            }
        });
        Ok(Self { address, shared })
    }

    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Clients connected (as of the last publish).
    pub fn clients(&self) -> usize {
        self.shared.clients.lock().map_or(0, |c| c.len())
    }

    /// Messages dropped for clients whose queue was full.
    pub fn dropped(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Clients that spoke version 3 so far.
    pub fn v3_clients(&self) -> usize {
        self.shared.clients.lock().map_or(0, |c| {
            c.iter().filter(|c| c.v3.load(Ordering::Relaxed)).count()
        })
    }

    /// Queue `message` for every client; never waits.
    pub fn publish(&self, message: Vec<u8>) {
        let m = Arc::new(message);
        self.send(|_| Some(Arc::clone(&m)));
    }

    /// Queue the version-1 form for clients that did not speak version 3
    /// (`None`: nothing for them) and the version-2 form for those that
    /// did; never waits.
    pub fn publish_versions(&self, v1: Option<Vec<u8>>, v2: Vec<u8>) {
        let (v1, v2) = (v1.map(Arc::new), Arc::new(v2));
        self.send(|v3| {
            if v3 {
                Some(Arc::clone(&v2))
            } else {
                v1.clone()
            }
        });
    }

    fn send(&self, message: impl Fn(bool) -> Option<Arc<Vec<u8>>>) {
        let Ok(mut clients) = self.shared.clients.lock() else {
            return;
        };
        clients.retain(|c| {
            let Some(m) = message(c.v3.load(Ordering::Relaxed)) else {
                // Nothing for it this time; a client gone is noticed later.
                return true;
            };
            match c.queue.try_send(m) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) => {
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    true
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Ok(mut c) = self.shared.clients.lock() {
            c.clear();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{HEADER_BYTES, TRANSFORM_BYTES, Transform, decode};
    use std::io::Read;
    use std::time::Instant;

    fn wait_for_clients(server: &Server, n: usize) {
        let start = Instant::now();
        while server.clients() < n {
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "clients did not connect"
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Bytes a client might send: anything, or messages of the protocol
    /// damaged in a few places (a header that decodes, then a lie).
    fn client_bytes() -> impl proptest::strategy::Strategy<Value = Vec<u8>> {
        use proptest::prelude::*;
        let damaged = (
            any::<u16>(),
            proptest::collection::vec(any::<u8>(), 0..200),
            proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..4),
            any::<prop::sample::Index>(),
        )
            .prop_map(|(version, body, edits, cut)| {
                let mut m = crate::encode(version, "STATUS", "client", 0, &body);
                m.extend(crate::encode(2, "GET_TRANSFORM", "client", 1, &[]));
                for (i, b) in edits {
                    let at = i.index(m.len());
                    m[at] = b;
                }
                m.truncate(cut.index(m.len() + 1));
                m
            });
        prop_oneof![proptest::collection::vec(any::<u8>(), 0..600), damaged]
    }

    fn fuzz_client_bytes(cases: u32) {
        use proptest::test_runner::{Config, TestRunner};
        let mut runner = TestRunner::new(Config {
            cases,
            ..Config::default()
        });
        runner
            .run(&client_bytes(), |bytes| {
                let v3 = AtomicBool::new(false);
                read_client(std::io::Cursor::new(&bytes), &v3);
                let _ = crate::decode(&bytes);
                let _ = crate::decode_header(&bytes);
                let _ = crate::split_v2(&bytes);
                let _ = Transform::from_body(&bytes);
                Ok(())
            })
            .expect("no panic on any bytes from a client");
    }

    #[test]
    fn any_bytes_from_a_client_are_read_or_refused_without_a_panic() {
        fuzz_client_bytes(2_000);
    }

    #[test]
    #[ignore = "a million client byte streams: seconds in release, minutes in debug"]
    fn a_million_client_byte_streams_are_read_or_refused_without_a_panic() {
        fuzz_client_bytes(1_000_000);
    }

    #[test]
    fn garbage_from_clients_leaves_the_server_serving_the_others() {
        let server = Server::bind("127.0.0.1:0").unwrap();
        // A client that claims a body of 2^63 bytes, one that sends noise,
        // one that sends half a header and hangs up.
        let mut huge = crate::encode(2, "STATUS", "x", 0, &[]);
        huge[42..50].copy_from_slice(&(1u64 << 63).to_be_bytes());
        let noise: Vec<u8> = (0..10_000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        let mut rude = Vec::new();
        for bytes in [huge, noise, vec![0u8; 30]] {
            let mut c = TcpStream::connect(server.address()).unwrap();
            let _ = c.write_all(&bytes);
            rude.push(c);
        }
        drop(rude.pop());
        let mut good = TcpStream::connect(server.address()).unwrap();
        wait_for_clients(&server, 4);
        let t = Transform::from_pose([1.0, 2.0, 0.5], 0.3, 0.2);
        let deadline = Instant::now() + Duration::from_secs(5);
        let mut head = [0u8; HEADER_BYTES];
        good.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        // Published until the good client has its first message whole.
        loop {
            assert!(Instant::now() < deadline, "the good client got nothing");
            server.publish(t.message("TX", 1.0));
            if good.read_exact(&mut head).is_ok() {
                break;
            }
        }
        good.set_read_timeout(None).unwrap();
        let mut body = [0u8; TRANSFORM_BYTES];
        good.read_exact(&mut body).unwrap();
        let mut whole = head.to_vec();
        whole.extend_from_slice(&body);
        let (h, b) = decode(&whole).unwrap();
        assert_eq!(h.kind, "TRANSFORM");
        assert_eq!(Transform::from_body(b), Transform::from_body(&t.body()));
    }

    #[test]
    fn two_clients_get_the_poses_and_a_stalled_one_holds_nobody_up() {
        let server = Server::bind("127.0.0.1:0").unwrap();
        let mut reader = TcpStream::connect(server.address()).unwrap();
        // Connected and never read: its socket buffer fills, then its queue.
        let _stalled = TcpStream::connect(server.address()).unwrap();
        wait_for_clients(&server, 2);
        let t = Transform::from_pose([1.0, 2.0, 0.5], 0.7, 0.2);
        let msg = t.message("TX", 12.5);
        server.publish(msg.clone());
        let mut buf = vec![0u8; HEADER_BYTES + TRANSFORM_BYTES];
        reader.read_exact(&mut buf).unwrap();
        let (h, body) = decode(&buf).unwrap();
        assert_eq!(h.kind, "TRANSFORM");
        assert_eq!(
            Transform::from_body(body).unwrap().translation_mm,
            [1000.0, 2000.0, 500.0]
        );
        // 20 000 messages (2 MB) to a client that reads nothing: publish
        // never waits, the stalled client's overflow is dropped.
        let start = Instant::now();
        for _ in 0..20_000 {
            server.publish(msg.clone());
        }
        assert!(
            start.elapsed() < Duration::from_secs(2),
            "{:?}",
            start.elapsed()
        );
        assert!(server.dropped() > 0);
        // The reading client still receives whole, valid messages.
        reader.read_exact(&mut buf).unwrap();
        assert!(decode(&buf).is_ok());
    }

    #[test]
    fn a_client_that_speaks_version_3_gets_the_metadata_the_other_does_not() {
        let server = Server::bind("127.0.0.1:0").unwrap();
        let mut old = TcpStream::connect(server.address()).unwrap();
        let mut new = TcpStream::connect(server.address()).unwrap();
        wait_for_clients(&server, 2);
        // Any message of header version 2 announces version 3.
        new.write_all(&crate::encode_v2("STATUS", "", 0, 1, &[0; 30], &[]))
            .unwrap();
        let start = Instant::now();
        while server.v3_clients() < 1 {
            assert!(start.elapsed() < Duration::from_secs(5), "not seen as v3");
            std::thread::sleep(Duration::from_millis(5));
        }
        let t = Transform::from_pose([0.1, 0.2, 0.3], 0.5, 0.6);
        let meta = [("TransformStatus", "OK")];
        server.publish_versions(
            Some(t.message("TX", 1.0)),
            t.message_v2("TX", 1.0, 1, &meta),
        );
        // Without a version-1 form, an old client gets nothing, the new one
        // the version-2 message.
        server.publish_versions(
            None,
            t.message_v2("TX", 2.0, 2, &[("TransformStatus", "INVALID")]),
        );
        let mut buf = vec![0u8; HEADER_BYTES + TRANSFORM_BYTES];
        old.read_exact(&mut buf).unwrap();
        assert_eq!(decode(&buf).unwrap().0.version, 1);
        old.set_read_timeout(Some(Duration::from_millis(100)))
            .unwrap();
        assert!(
            old.read(&mut [0u8; 1]).is_err(),
            "an old client got a v2 message"
        );
        for (ts, status) in [(1.0, "OK"), (2.0, "INVALID")] {
            let mut head = [0u8; HEADER_BYTES];
            new.read_exact(&mut head).unwrap();
            let h = crate::decode_header(&head).unwrap();
            let mut body = vec![0u8; h.body_size as usize];
            new.read_exact(&mut body).unwrap();
            let mut whole = head.to_vec();
            whole.extend_from_slice(&body);
            let (h, body) = decode(&whole).unwrap();
            assert_eq!(h.version, 2);
            assert!((crate::timestamp_to_s(h.timestamp) - ts).abs() < 1e-9);
            let (content, meta) = crate::split_v2(body).unwrap();
            assert_eq!(Transform::from_body(content).unwrap().normal(), {
                let n = t.normal();
                n.map(|v| f64::from(v as f32))
            });
            assert_eq!(meta, vec![("TransformStatus".into(), status.into())]);
        }
    }
}
