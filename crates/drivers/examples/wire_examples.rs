//! Prints the wire bytes of one example of every sensor-network message,
//! as used in `docs/protocols.md` (`cargo run -p drivers --example
//! wire_examples`).

use drivers::sensornet::{
    Coil, CoilResult, DftLength, Frame, Identity, NodeErrorCode, PathMode, PointResult, RawChunk,
    Reply, Request, SignalPath, Status, message::kind,
};
use drivers::transport::to_hex;

fn show(what: &str, frame: &Frame) {
    let body = frame.body().expect("example frames are small");
    let wire = frame.encode().expect("example frames are small");
    println!(
        "{what}\n  body {}\n  wire {}\n",
        to_hex(&body),
        to_hex(&wire)
    );
}

fn main() {
    let node = 7;
    let req = |r: Request, seq| r.to_frame(node, 0, seq);
    let rep = |r: Reply, seq| r.to_frame(0, node, seq).expect("example replies encode");
    show("identify", &req(Request::Identify, 1));
    show(
        "identity",
        &rep(
            Reply::Identity(Identity {
                address: node,
                firmware: "mlps-node 1.0".into(),
            }),
            1,
        ),
    );
    show("get status", &req(Request::GetStatus, 2));
    show(
        "status",
        &rep(
            Reply::Status(Status {
                uptime_ms: 123_456,
                last_point: Some(41),
            }),
            2,
        ),
    );
    show("get mux threshold", &req(Request::GetMuxThreshold, 3));
    show(
        "set mux threshold 0.8",
        &req(Request::SetMuxThreshold(0.8), 4),
    );
    show("mux threshold 0.8", &rep(Reply::MuxThreshold(0.8), 4));
    show("get DFT length", &req(Request::GetDftLength, 5));
    show(
        "set DFT length 4096",
        &req(Request::SetDftLength(DftLength::N4096), 6),
    );
    show(
        "DFT length 4096",
        &rep(Reply::DftLength(DftLength::N4096), 6),
    );
    show("get path mode", &req(Request::GetPathMode, 7));
    show(
        "set path mode at",
        &req(Request::SetPathMode(PathMode::At), 8),
    );
    show("path mode at", &rep(Reply::PathMode(PathMode::At), 8));
    show(
        "trigger point 42 (broadcast)",
        &Request::Trigger { point: 42 }.to_frame(255, 0, 9),
    );
    show(
        "trigger point 42 (unicast)",
        &req(Request::Trigger { point: 42 }, 10),
    );
    show("triggered 42", &rep(Reply::Triggered { point: 42 }, 10));
    show(
        "read result 42",
        &req(Request::ReadResult { point: 42 }, 11),
    );
    show("not ready 42", &rep(Reply::NotReady { point: 42 }, 11));
    let coil = |re, im, path, saturated, peak| CoilResult {
        re,
        im,
        path,
        saturated,
        peak,
    };
    show(
        "result 42",
        &rep(
            Reply::Result(PointResult {
                point: 42,
                dft_length: DftLength::N1024,
                coils: [
                    coil(0.5, -0.25, SignalPath::Amp, false, 1200),
                    coil(0.125, 0.0, SignalPath::Amp, false, 310),
                    coil(-1.0, 2.0, SignalPath::At, true, 2048),
                ],
            }),
            11,
        ),
    );
    show(
        "error: never sampled",
        &rep(
            Reply::Error {
                request: kind::READ_RESULT,
                code: NodeErrorCode::NeverSampled,
            },
            11,
        ),
    );
    show(
        "read raw coil y, offset 100, 4 samples",
        &req(
            Request::ReadRaw {
                coil: Coil::Y,
                offset: 100,
                count: 4,
            },
            12,
        ),
    );
    show(
        "raw samples",
        &rep(
            Reply::Raw(RawChunk {
                point: 42,
                coil: Coil::Y,
                path: SignalPath::Amp,
                offset: 100,
                total: DftLength::N1024,
                samples: vec![-2048, -1, 0, 2047],
            }),
            12,
        ),
    );
}
