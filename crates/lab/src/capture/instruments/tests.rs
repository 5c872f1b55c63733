use super::*;
use crate::capture::link::Connector;
use drivers::transport::{MemoryTransport, Transport};
use std::path::PathBuf;

/// A TX board whose port still holds the reply to a question of a host
/// that was killed before reading it: the next host's `*IDN?` must get
/// the identity, not that stale "0".
#[test]
fn input_waiting_on_a_port_just_opened_is_not_taken_as_a_reply() {
    let connect = Connector::new(|role| {
        let (host, mut dev) = MemoryTransport::pair(role, "board");
        if role != "tx" {
            return Some(Box::new(host) as BoxTransport);
        }
        dev.write_all(b"0\n").unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 64];
            while let Ok(n) = dev.read(&mut buf, Duration::from_secs(5)) {
                if buf[..n].starts_with(b"*IDN?") {
                    let _ = dev.write_all(b"MLPS,TX-1,7,1.0\n");
                }
            }
        });
        Some(Box::new(host) as BoxTransport)
    });
    let port = |p: &str| PortConfig {
        path: PathBuf::from(p),
        baud: 115_200,
    };
    let devices = DevicesConfig {
        gateway: port("gateway"),
        tx: port("tx"),
        tachymeter: None,
        positioner: None,
    };
    let inst = Instruments::open(
        &devices,
        &CaptureConfig::default(),
        &LinkMode::InProcess(connect),
    )
    .unwrap();
    let rt = crate::capture::commands::runtime().unwrap();
    let id = rt.block_on(inst.tx.run(|t| t.identify())).unwrap();
    assert_eq!(id.model, "TX-1");
    inst.close().unwrap();
}
