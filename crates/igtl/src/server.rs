//! The OpenIGTLink server: clients connect over TCP, and every published
//! message goes to each of them through a short queue of its own, written
//! by the client's own thread. A client that reads slowly loses messages
//! (counted) instead of holding up the track: publishing never waits on a
//! socket.

use std::io::Write;
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// Messages a client may have waiting before newer ones are dropped.
pub const QUEUE: usize = 8;

#[derive(Debug)]
struct Shared {
    clients: Mutex<Vec<SyncSender<Arc<Vec<u8>>>>>,
    dropped: AtomicU64,
    stop: AtomicBool,
}

/// A running server; dropping it stops accepting.
#[derive(Debug)]
pub struct Server {
    address: SocketAddr,
    shared: Arc<Shared>,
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
                        if let Ok(mut c) = s.clients.lock() {
                            c.push(tx);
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

    /// Queue `message` for every client; never waits.
    pub fn publish(&self, message: Vec<u8>) {
        let message = Arc::new(message);
        let Ok(mut clients) = self.shared.clients.lock() else {
            return;
        };
        clients.retain(|c| match c.try_send(Arc::clone(&message)) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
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
}
