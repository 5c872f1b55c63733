//! A standard client receives the poses: the Python `pyigtl` package
//! connects to the server and reads one TRANSFORM, and a second client
//! that speaks protocol version 3 reads its status from the metadata.
//! Skipped (passing, with a note) where Python or pyigtl is absent
//! (`pip install pyigtl`), except under CI, which installs it (.ci/run)
//! and where a missing client is a failure.

use igtl::Transform;
use igtl::server::Server;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const CLIENT: &str = r#"
import json, sys, pyigtl
client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=int(sys.argv[1]))
msg = client.wait_for_message("TX", timeout=20)
print(json.dumps({"matrix": msg.matrix.tolist(), "timestamp": msg.timestamp}))
client.stop()
"#;

/// Whether the client can run; where it cannot, the test is skipped with a
/// note, except under CI, where that is a failure.
fn have_pyigtl() -> bool {
    let found = Command::new("python3")
        .args(["-c", "import pyigtl"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        found || std::env::var_os("CI").is_none(),
        "python3 with pyigtl is not available under CI"
    );
    if !found {
        eprintln!("skipped: python3 with pyigtl is not available");
    }
    found
}

#[test]
fn pyigtl_receives_the_position_normal_and_time() {
    if !have_pyigtl() {
        return;
    }
    let server = Server::bind("127.0.0.1:0").expect("binds");
    let mut child = Command::new("python3")
        .args(["-c", CLIENT, &server.address().port().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let (el, az) = (1.2_f64, -0.8_f64);
    let t = Transform::from_pose([2.5, 1.25, 0.75], el, az);
    let t_s = 1_765_000_000.5;
    let start = Instant::now();
    // Publish at 50 Hz until the client has what it waits for.
    while child.try_wait().expect("waits").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "pyigtl got nothing"
        );
        server.publish(t.message("TX", t_s));
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The line is {"matrix": [[...] x4], "timestamp": t}.
    let numbers: Vec<f64> = stdout
        .split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e' || c == '+'))
        .filter(|s| !s.is_empty())
        .filter_map(|s| s.parse().ok())
        .collect();
    assert_eq!(numbers.len(), 17, "{stdout}");
    let m = |r: usize, c: usize| numbers[4 * r + c];
    let n = [el.sin() * az.cos(), el.sin() * az.sin(), el.cos()];
    for (r, nr) in n.iter().enumerate() {
        assert!((m(r, 2) - nr).abs() < 1e-6, "normal row {r}: {stdout}");
    }
    for (r, p) in [2500.0, 1250.0, 750.0].iter().enumerate() {
        assert!((m(r, 3) - p).abs() < 1e-3, "position row {r}: {stdout}");
    }
    assert!((numbers[16] - t_s).abs() < 1e-3, "timestamp: {stdout}");
}

/// A pyigtl client that announces protocol version 3 (it sends a message
/// of header version 2) and prints the first TRANSFORM with metadata.
const CLIENT_V3: &str = r#"
import json, sys, time, pyigtl
client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=int(sys.argv[1]))
hello = pyigtl.StringMessage("hello", device_name="Client")
hello.header_version = 2
start = time.time()
while time.time() - start < 20:
    client.send_message(hello, wait=True)
    msg = client.wait_for_message("TX", timeout=1)
    if msg is not None and msg.header_version >= 2 and msg.metadata:
        print(json.dumps({"matrix": msg.matrix.tolist(), "timestamp": msg.timestamp,
                          "metadata": msg.metadata}))
        break
client.stop()
"#;

#[test]
fn a_pyigtl_client_that_speaks_version_3_gets_the_transform_status() {
    if !have_pyigtl() {
        return;
    }
    let server = Server::bind("127.0.0.1:0").expect("binds");
    let mut child = Command::new("python3")
        .args(["-c", CLIENT_V3, &server.address().port().to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("python3 runs");
    let t = Transform::from_pose([0.5, 1.5, 2.5], 0.3, 1.9);
    let meta = [("TransformStatus", "OK"), ("Status", "partial")];
    let start = Instant::now();
    let mut id = 0;
    while child.try_wait().expect("waits").is_none() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "pyigtl got nothing"
        );
        id += 1;
        server.publish_versions(
            Some(t.message("TX", 10.0)),
            t.message_v2("TX", 10.0, id, &meta),
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let out = child.wait_with_output().expect("output");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains(r#""metadata": {"TransformStatus": "OK", "Status": "partial"}"#),
        "{stdout}"
    );
    assert!(stdout.contains("1500.0"), "position: {stdout}");
}
