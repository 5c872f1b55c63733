//! `rig sim serve` as a script starts it: in the background, its standard
//! input /dev/null. It serves until signalled; only `--stop-at-eof` makes
//! the end of input stop it.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn serve(out: &std::path::Path, extra: &[&str]) -> (Child, BufReader<std::process::ChildStdout>) {
    let scenario = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../fixtures/scenarios/office.toml"
    );
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .args([
            "sim",
            "serve",
            "--scenario",
            scenario,
            "--speed",
            "0",
            "--out",
        ])
        .arg(out)
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starts rig sim serve");
    let stdout = BufReader::new(child.stdout.take().expect("stdout"));
    (child, stdout)
}

/// Reads lines until one starting with `prefix`, or the end of output.
fn line_starting(stdout: &mut BufReader<std::process::ChildStdout>, prefix: &str) -> String {
    let mut line = String::new();
    loop {
        line.clear();
        if stdout.read_line(&mut line).expect("reads stdout") == 0 {
            panic!("output ended before a line starting with {prefix:?}");
        }
        if line.starts_with(prefix) {
            return line;
        }
    }
}

fn wait(child: &mut Child, within: Duration) -> Option<std::process::ExitStatus> {
    let start = Instant::now();
    while start.elapsed() < within {
        if let Some(status) = child.try_wait().expect("polls the server") {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

#[test]
fn a_server_with_stdin_at_its_end_serves_until_sigterm() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut child, mut stdout) = serve(dir.path(), &[]);
    line_starting(&mut stdout, "wrote ");
    // /dev/null has ended long before this: the server must still run.
    if let Some(status) = wait(&mut child, Duration::from_millis(700)) {
        panic!("the server stopped by itself: {status}");
    }
    let kill = Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("runs kill");
    assert!(kill.success());
    let status = wait(&mut child, Duration::from_secs(10)).expect("stops on SIGTERM");
    assert!(status.success(), "{status}");
    assert!(line_starting(&mut stdout, "stopped").starts_with("stopped (SIGTERM)"));
}

#[test]
fn stop_at_eof_stops_at_the_end_of_stdin() {
    let dir = tempfile::tempdir().expect("temp dir");
    let (mut child, mut stdout) = serve(dir.path(), &["--stop-at-eof"]);
    let status = wait(&mut child, Duration::from_secs(20)).expect("stops by itself");
    assert!(status.success(), "{status}");
    let line = line_starting(&mut stdout, "stopped");
    assert!(
        line.starts_with("stopped (end of standard input)"),
        "{line}"
    );
}

#[test]
fn the_served_rig_toml_works_from_any_folder_by_a_relative_or_absolute_path() {
    // The lab served into a relative folder, as `just sim` does.
    let root = tempfile::tempdir().expect("temp dir");
    let mut child = Command::new(env!("CARGO_BIN_EXE_rig"))
        .current_dir(root.path())
        .args([
            "sim",
            "serve",
            "--scenario",
            concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../fixtures/scenarios/office.toml"
            ),
            "--speed",
            "0",
            "--out",
            "out/lab",
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starts rig sim serve");
    let mut stdout = BufReader::new(child.stdout.take().expect("stdout"));
    line_starting(&mut stdout, "wrote ");
    let text = std::fs::read_to_string(root.path().join("out/lab/rig.toml")).expect("rig.toml");
    assert!(
        text.contains("path = \"ports/gateway\""),
        "the ports are relative to rig.toml's folder: {text}"
    );
    let absolute = root.path().join("out/lab/rig.toml");
    let elsewhere = tempfile::tempdir().expect("temp dir");
    for (cwd, config) in [
        (elsewhere.path(), absolute.to_str().expect("utf-8")),
        (root.path(), "out/lab/rig.toml"),
        (&root.path().join("out/lab"), "rig.toml"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_rig"))
            .current_dir(cwd)
            .args(["devices", "--config", config])
            .output()
            .expect("runs rig devices");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "from {}: {}{}",
            cwd.display(),
            stdout,
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("node   8: firmware"), "{stdout}");
    }
    Command::new("kill")
        .args(["-TERM", &child.id().to_string()])
        .status()
        .expect("runs kill");
    let status = wait(&mut child, Duration::from_secs(10)).expect("stops on SIGTERM");
    assert!(status.success(), "{status}");
}
