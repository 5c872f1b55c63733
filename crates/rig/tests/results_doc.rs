//! docs/results.md is what `rig demo --markdown` prints, byte for byte: the
//! office demo through the instruments, then office-real's offline, as the
//! Justfile's `results` recipe writes it. A change of any figure the demo
//! computes fails here until the file is written again.

use std::path::Path;
use std::process::Command;

/// The Markdown `rig demo` prints with `args`, run from the workspace's top
/// as the recipe runs it, its files in a folder of its own.
fn demo_markdown(args: &[&str]) -> String {
    let top = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let out = tempfile::tempdir().expect("a temporary folder");
    let run = Command::new(env!("CARGO_BIN_EXE_rig"))
        .current_dir(&top)
        .args(["demo", "--markdown", "--out"])
        .arg(out.path())
        .args(args)
        .output()
        .expect("runs rig demo");
    assert!(
        run.status.success(),
        "rig demo --markdown {args:?} failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    String::from_utf8(run.stdout).expect("the Markdown is UTF-8")
}

#[test]
fn docs_results_md_is_what_the_demo_prints() {
    let office = demo_markdown(&[]);
    let real = demo_markdown(&[
        "--offline",
        "--scenario",
        "crates/fixtures/scenarios/office-real.toml",
    ]);
    let printed = format!("{office}\n{real}");
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/results.md");
    let committed = std::fs::read_to_string(&path).expect("docs/results.md is there");
    assert!(
        !printed.contains("took "),
        "the timing is not in the Markdown"
    );
    assert!(
        committed == printed,
        "docs/results.md is not what `just results` writes now; write it again.\n--- committed\n{committed}\n--- printed\n{printed}"
    );
}
