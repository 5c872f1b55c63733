//! The drivers over a real pseudo-terminal pair: the device end on the
//! master, the driver opening the slave by path as it would a USB adapter.
//! A recorder on the host side then proves the transcript replays the same
//! session without the device.

#![cfg(unix)]

use std::thread;
use std::time::Duration;

use drivers::sensornet::{FrameDecoder, Identity, Reply, Request, SensorNetConfig, SensorNetwork};
use drivers::transport::{Recorder, Replay, SerialTransport, Transport};
use serialport::{SerialPort, TTYPort};

/// Answers identify and get-DFT-length for every node until the host closes
/// its end (the master then reads EIO). It must not close first: closing the
/// master hangs up the slave and drops replies not yet read.
fn gateway(mut end: SerialTransport) -> thread::JoinHandle<()> {
    thread::spawn(move || {
        let mut dec = FrameDecoder::new();
        let mut buf = [0u8; 256];
        loop {
            let n = match end.read(&mut buf, Duration::from_millis(50)) {
                Ok(n) => n,
                Err(e) if e.is_timeout() => continue,
                Err(_) => return,
            };
            for frame in dec.push_all(&buf[..n]).into_iter().flatten() {
                let reply = match frame.request() {
                    Ok(Request::Identify) => Reply::Identity(Identity {
                        address: frame.dst,
                        firmware: "pty-node 0.1".into(),
                    }),
                    Ok(Request::GetDftLength) => {
                        Reply::DftLength(drivers::sensornet::DftLength::N4096)
                    }
                    _ => continue,
                };
                let wire = reply
                    .to_frame(frame.src, frame.dst, frame.seq)
                    .and_then(|f| f.encode())
                    .expect("reply encodes");
                if end.write_all(&wire).is_err() {
                    return;
                }
            }
        }
    })
}

#[test]
fn sensor_network_over_a_pseudo_terminal_records_and_replays() {
    let (master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    let path = slave.name().expect("slave has a path");
    let device = SerialTransport::from_port("emulated gateway", Box::new(master));
    let emulator = gateway(device);

    let port = SerialTransport::open("gateway", &path, 115_200, Duration::from_secs(1))
        .expect("open the slave by path");
    // Only now may the pair's own slave handle go: before, reads on the
    // master would fail with EIO.
    drop(slave);

    let dir = tempfile::tempdir().unwrap();
    let transcript = dir.path().join("gateway.jsonl");
    let recorder = Recorder::create(port, &transcript).unwrap();
    let config = SensorNetConfig {
        timeout: Duration::from_millis(500),
        budget: Duration::from_millis(1500),
        backoff: Duration::ZERO,
        broadcast_repeats: 1,
    };
    let mut net = SensorNetwork::new(recorder, config.clone());
    for address in [3u8, 17] {
        let id = net.identify(address).unwrap();
        assert_eq!(id.address, address);
        assert_eq!(id.firmware, "pty-node 0.1");
        assert_eq!(net.dft_length(address).unwrap().samples(), 4096);
    }
    drop(net);
    emulator.join().unwrap();

    // The same session against the transcript, device and port gone.
    let replay = Replay::open(&transcript).unwrap();
    assert!(replay.name().starts_with("gateway ("), "{}", replay.name());
    let mut net = SensorNetwork::new(replay, config.clone());
    for address in [3u8, 17] {
        assert_eq!(net.identify(address).unwrap().address, address);
        assert_eq!(net.dft_length(address).unwrap().samples(), 4096);
    }
    net.transport().finish().unwrap();

    // A different session fails at its first differing byte.
    let mut net = SensorNetwork::new(Replay::open(&transcript).unwrap(), config);
    let err = net.identify(4).unwrap_err();
    assert!(err.to_string().contains("byte"), "{err}");
}

/// A port pulled out while another process still holds its master (an
/// inherited descriptor) stays silent rather than hanging up: the host's
/// read must still report the port gone once its path no longer names the
/// device it opened, and report plain timeouts while it does.
#[test]
fn a_port_whose_path_is_gone_or_moved_is_vanished_not_a_timeout() {
    use drivers::transport::TransportError;
    let dir = tempfile::tempdir().unwrap();
    let link = dir.path().join("gateway");
    let (master, slave) = TTYPort::pair().expect("pseudo-terminal pair");
    std::os::unix::fs::symlink(slave.name().unwrap(), &link).unwrap();
    let mut host = SerialTransport::open(
        "gateway",
        link.to_str().unwrap(),
        115_200,
        Duration::from_secs(1),
    )
    .unwrap();
    let mut buf = [0u8; 16];
    let t = Duration::from_millis(20);
    let e = host.read(&mut buf, t).unwrap_err();
    assert!(e.is_timeout(), "{e}");
    // The emulator lets go of the port, but a copy of its master lives on:
    // no hang-up reaches the host.
    let held = master.try_clone_native().unwrap();
    drop((master, slave));
    let e = host.read(&mut buf, t).unwrap_err();
    assert!(e.is_timeout(), "the path still names the device: {e}");
    std::fs::remove_file(&link).unwrap();
    let e = host.read(&mut buf, t).unwrap_err();
    assert!(matches!(e, TransportError::Vanished { .. }), "{e}");
    assert!(e.to_string().contains("no longer names"), "{e}");
    // Back at the same path, another pseudo-terminal behind it.
    let (other, other_slave) = TTYPort::pair().unwrap();
    std::os::unix::fs::symlink(other_slave.name().unwrap(), &link).unwrap();
    let e = host
        .write_all(b"x")
        .and_then(|()| host.read(&mut buf, t).map(|_| ()));
    assert!(matches!(e, Err(TransportError::Vanished { .. })), "{e:?}");
    // The new port opens and works.
    let mut again = SerialTransport::open(
        "gateway",
        link.to_str().unwrap(),
        115_200,
        Duration::from_secs(1),
    )
    .unwrap();
    let mut dev = SerialTransport::from_port("emulator", Box::new(other));
    dev.write_all(b"ok").unwrap();
    let mut got = Vec::new();
    while got.len() < 2 {
        let n = again.read(&mut buf, Duration::from_secs(1)).unwrap();
        got.extend_from_slice(&buf[..n]);
    }
    assert_eq!(got, b"ok");
    drop((held, other_slave));
}
