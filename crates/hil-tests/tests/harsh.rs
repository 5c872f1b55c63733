//! The rig under harsher faults, as a radio in a real building gives them:
//! frame loss 0.1 (and 0.2) per frame and receiver, byte corruption 0.01, a
//! node reboot and prisms not found at 0.1 per fine-adjust. Per seed, a
//! calibration capture and a trajectory capture of the office through the
//! virtual lab on pseudo-terminals, each killed with SIGKILL partway (a
//! child process, this binary in child mode) and continued with
//! `--resume`: every capture must complete with no operator action, hold
//! every point once and whole, and every value must equal the fault-free
//! capture's of the same seed (the lab draws every value from per-point,
//! per-sensor streams, so a value that differs was never measured).
//!
//! CI runs a reduced case; the full runs and the soak are `--ignored`
//! (commands in TESTING.md) and print what docs/reliability.md reports.

use fixtures::faults::{Device, Faults, PlanFilter, PortDrop, RebootNode, TxFault};
use fixtures::scenario::Scenario;
use hil_tests::*;
use lab::capture::CaptureSummary;
use lab::config::RigConfig;
use localize::capture::{Capture, CaptureKind};
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

/// Child mode: capture MLPS_HIL_POINTS points of MLPS_HIL_KIND into
/// MLPS_HIL_OUT with MLPS_HIL_CONFIG (resuming what is there), then print
/// the process's peak resident memory.
#[test]
fn child_capture() {
    let (Ok(config), Ok(out), Ok(kind), Ok(points)) = (
        std::env::var("MLPS_HIL_CONFIG"),
        std::env::var("MLPS_HIL_OUT"),
        std::env::var("MLPS_HIL_KIND"),
        std::env::var("MLPS_HIL_POINTS"),
    ) else {
        return;
    };
    let config = RigConfig::read(&PathBuf::from(config)).unwrap();
    let kind = if kind == "trajectory" {
        CaptureKind::Trajectory
    } else {
        CaptureKind::Calibration
    };
    let mut req = request(kind, PathBuf::from(out), Some(points.parse().unwrap()));
    req.resume = true;
    let summary = capture(&config, &req).unwrap();
    println!("port reopens {}", summary.port_reopens);
    let l = summary.link_total();
    println!(
        "radio link {} frames, {} retries, {} lost, {:.1} % answered",
        l.frames_sent,
        l.retries,
        l.lost,
        100.0 * l.success_rate()
    );
    println!(
        "peak RSS {} kB",
        peak_rss_kb(std::process::id()).unwrap_or(0)
    );
}

/// VmHWM of a process, kB.
fn peak_rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn spawn_child(config: &Path, out: &Path, kind: CaptureKind, points: u32) -> Child {
    Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_capture",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("MLPS_HIL_CONFIG", config)
        .env("MLPS_HIL_OUT", out)
        .env("MLPS_HIL_KIND", kind.to_string())
        .env("MLPS_HIL_POINTS", points.to_string())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap()
}

fn records(out: &Path) -> usize {
    std::fs::read_to_string(out)
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

/// Waits until `out` holds more than `n` records (or the child ended).
fn wait_for_records(child: &mut Child, out: &Path, n: usize, within: Duration) {
    let start = Instant::now();
    while records(out) <= n && start.elapsed() < within {
        if child.try_wait().unwrap().is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// rig.toml as `rig sim serve` wrote it, with faster radio timings when
/// asked (MLPS_HARSH_TIMEOUT_MS; the budget scales with it), written to
/// `dir/rig.toml`.
fn config_for(
    lab: &rig::serve::ServedLab,
    dir: &Path,
    timeout_ms: Option<u64>,
) -> (RigConfig, PathBuf) {
    let mut config = lab.config.clone();
    if let Some(t) = timeout_ms {
        let c = config.capture.get_or_insert_with(Default::default);
        c.reply_timeout_ms = t;
        c.radio_budget_ms = 20 * t;
    }
    let path = dir.join("rig.toml");
    std::fs::write(&path, config.to_toml()).unwrap();
    (config, path)
}

/// The fault-free captures of a seed.
fn baseline(scenario: &Scenario, seed: u64, dir: &Path, points: [u32; 2]) -> [Capture; 2] {
    let lab = lab_seeded(scenario, dir, Faults::none(), seed);
    let out = |k: CaptureKind| dir.join(format!("{k}.jsonl"));
    for (kind, n) in KINDS.into_iter().zip(points) {
        capture(&lab.config, &request(kind, out(kind), Some(n))).unwrap();
    }
    lab.server.stop().unwrap();
    KINDS.map(|k| read(&out(k)))
}

const KINDS: [CaptureKind; 2] = [CaptureKind::Calibration, CaptureKind::Trajectory];

fn lab_seeded(scenario: &Scenario, dir: &Path, faults: Faults, seed: u64) -> rig::serve::ServedLab {
    let mut options = fixtures::serve::ServeOptions::new(seed);
    options.speed = 0.0;
    options.faults = faults;
    rig::serve::start(scenario, dir, options).expect("the virtual lab starts")
}

/// What one capture (killed, then resumed) gave.
#[derive(Debug)]
struct Outcome {
    kind: CaptureKind,
    points: u32,
    killed_at: u32,
    summary: CaptureSummary,
    wall_s: f64,
}

/// One seed at one rate: both captures under `faults`, each killed after a
/// third of its points and resumed in this process; checked against the
/// fault-free captures.
fn run_seed(
    scenario: &Scenario,
    seed: u64,
    faults: &Faults,
    points: [u32; 2],
    timeout_ms: Option<u64>,
) -> Vec<Outcome> {
    let dir = tempfile::tempdir().unwrap();
    let base = baseline(scenario, seed, &dir.path().join("base"), points);
    let lab_dir = dir.path().join("lab");
    let lab = lab_seeded(scenario, &lab_dir, faults.clone(), seed);
    let (config, config_path) = config_for(&lab, dir.path(), timeout_ms);
    let mut outcomes = Vec::new();
    for ((kind, n), base) in KINDS.into_iter().zip(points).zip(&base) {
        let out = dir.path().join(format!("{kind}.jsonl"));
        let started = Instant::now();
        let mut child = spawn_child(&config_path, &out, kind, n);
        wait_for_records(&mut child, &out, (n / 3) as usize, Duration::from_secs(600));
        // SIGKILL: no destructor, no flush, as a power cut.
        let _ = child.kill();
        let _ = child.wait();
        let killed_at = records(&out) as u32;
        let mut req = request(kind, out.clone(), Some(n));
        req.resume = true;
        let summary = capture(&config, &req)
            .unwrap_or_else(|e| panic!("seed {seed} {kind}: the resumed capture stopped: {e}"));
        let c = read(&out);
        assert_eq!(ks(&c), (0..n).collect::<Vec<_>>(), "seed {seed} {kind}");
        assert_whole(&c, &config);
        assert_same_readings(&c, base);
        outcomes.push(Outcome {
            kind,
            points: n,
            killed_at,
            summary,
            wall_s: started.elapsed().as_secs_f64(),
        });
    }
    lab.server.stop().unwrap();
    outcomes
}

fn print_row(seed: u64, rate: f64, o: &Outcome) {
    let s = &o.summary;
    let l = s.link_total();
    println!(
        "| {rate} | {seed} | {} | {} | {} | {} | {} reboots, {} re-triggers, {} prism searches ({} aimed from two, {} measured again) | {} frames, {} retries, {} lost, {:.0} % answered | {:.1} s |",
        o.kind,
        o.points,
        o.killed_at,
        s.resumed_from,
        s.node_reboots,
        s.retriggers,
        s.prism_searches,
        s.prisms_aimed_from_two,
        s.prism_rounds,
        l.frames_sent,
        l.retries,
        l.lost,
        100.0 * l.success_rate(),
        o.wall_s
    );
}

/// CI's reduced run: one seed, frame loss 0.1, a few points of each kind,
/// shorter radio timeouts.
#[test]
fn harsh_faults_reduced_killed_and_resumed_lose_nothing() {
    let scenario = office();
    let address = scenario.sensors[3].address.0;
    let faults = Faults::harsh_radio(0.1, address, 2);
    let outcomes = run_seed(&scenario, scenario.seed(), &faults, [6, 6], Some(30));
    for o in &outcomes {
        print_row(scenario.seed(), 0.1, o);
        assert!(o.summary.link_total().retries > 0, "{o:?}");
    }
}

/// A capture in another process than the lab, the gateway's port gone
/// for a second: the host must see the port go (a hang-up, or its path no
/// longer naming the device it opened) and reopen it, rather than spend its
/// radio budget on timeouts. The child is spawned after the lab made its
/// pseudo-terminals, so a master inherited across the spawn would keep the
/// old port alive in the child.
#[test]
fn a_gateway_port_gone_under_a_capture_in_another_process_is_reopened() {
    const POINTS: u32 = 6;
    let scenario = office();
    let dir = tempfile::tempdir().unwrap();
    let [_, base] = baseline(
        &scenario,
        scenario.seed(),
        &dir.path().join("base"),
        [1, POINTS],
    );
    let faults = Faults {
        port_drop: Some(PortDrop {
            device: Device::Gateway,
            at_point: 3,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let lab = lab_seeded(&scenario, &dir.path().join("lab"), faults, scenario.seed());
    // The soak's timings: a 1 s radio budget no longer than the outage.
    let (config, config_path) = config_for(&lab, dir.path(), Some(50));
    let out = dir.path().join("trajectory.jsonl");
    let child = spawn_child(&config_path, &out, CaptureKind::Trajectory, POINTS);
    let output = child.wait_with_output().unwrap();
    let stats = lab.server.stop().unwrap();
    assert!(output.status.success(), "{output:?}");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let reopens: u32 = stdout
        .lines()
        .find_map(|l| l.split("port reopens ").nth(1))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or_else(|| panic!("the child reports its reopens: {stdout}"));
    assert_eq!((stats.port_drops, stats.port_restores), (1, 1));
    assert!(reopens >= 1, "{stdout}");
    let c = read(&out);
    assert_eq!(ks(&c), (0..POINTS).collect::<Vec<_>>());
    assert_whole(&c, &config);
    assert_same_readings(&c, &base);
}

/// The full runs: five seeds, frame loss 0.1 and 0.2, 40 calibration and
/// 100 trajectory points. MLPS_HARSH_TIMEOUT_MS shortens the radio timings
/// (default: rig.toml's); MLPS_HARSH_SEEDS sets how many seeds,
/// MLPS_HARSH_RATES which frame-loss rates (default `0.1,0.2`).
#[test]
#[ignore = "minutes: the harsher rows of docs/reliability.md"]
fn harsh_faults_report() {
    let scenario = office();
    let address = scenario.sensors[3].address.0;
    let timeout_ms = std::env::var("MLPS_HARSH_TIMEOUT_MS")
        .ok()
        .and_then(|t| t.parse().ok());
    let seeds: u64 = std::env::var("MLPS_HARSH_SEEDS")
        .ok()
        .and_then(|t| t.parse().ok())
        .unwrap_or(5);
    println!(
        "| frame loss | seed | capture | points | killed at | resumed from | recoveries | radio link | wall |"
    );
    println!("|---|---|---|---:|---:|---:|---|---|---:|");
    let rates: Vec<f64> = std::env::var("MLPS_HARSH_RATES")
        .ok()
        .map(|r| r.split(',').filter_map(|x| x.trim().parse().ok()).collect())
        .unwrap_or_else(|| vec![0.1, 0.2]);
    for rate in rates {
        for seed in scenario.seed()..scenario.seed() + seeds {
            let faults = Faults::harsh_radio(rate, address, 10);
            for o in run_seed(&scenario, seed, &faults, [40, 100], timeout_ms) {
                print_row(seed, rate, &o);
            }
        }
    }
}

/// The soak: a 2000-point trajectory at full speed with every fault at a
/// modest rate (no silent node: it stops a capture by design), in a child
/// process whose peak resident memory is read at 200 points and at the end.
#[test]
#[ignore = "minutes: the soak of docs/reliability.md"]
fn soak_2000_points_memory_stays_flat() {
    const POINTS: u32 = 2000;
    let text = fixtures::scenario::OFFICE_TOML.replacen("points = 100", "points = 2000", 1);
    assert_ne!(text, fixtures::scenario::OFFICE_TOML);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("office-2000.toml");
    std::fs::write(&path, text).unwrap();
    let scenario = Scenario::load(&path).unwrap();
    let address = scenario.sensors[3].address.0;
    let timeout_ms = std::env::var("MLPS_HARSH_TIMEOUT_MS")
        .ok()
        .and_then(|t| t.parse().ok());
    let faults = Faults {
        frame_loss: 0.05,
        byte_corruption: 0.005,
        duplicate_replies: 0.05,
        reply_delay_ms: 2,
        no_target: 0.05,
        reboot_node: Some(RebootNode {
            address,
            at_point: 500,
            plan: PlanFilter::Any,
        }),
        tx_fault: Some(TxFault {
            at_point: 1000,
            plan: PlanFilter::Any,
        }),
        port_drop: Some(PortDrop {
            device: Device::Gateway,
            at_point: 1500,
            seconds: 1.0,
            plan: PlanFilter::Any,
        }),
        ..Faults::none()
    };
    let seed = scenario.seed();
    let lab = lab_seeded(&scenario, &dir.path().join("lab"), faults, seed);
    let (config, config_path) = config_for(&lab, dir.path(), timeout_ms);
    let out = dir.path().join("trajectory.jsonl");
    let started = Instant::now();
    let mut child = spawn_child(&config_path, &out, CaptureKind::Trajectory, POINTS);
    wait_for_records(&mut child, &out, 200, Duration::from_secs(3600));
    let at_200 = peak_rss_kb(child.id());
    let output = child.wait_with_output().unwrap();
    assert!(output.status.success(), "{output:?}");
    let wall = started.elapsed().as_secs_f64();
    let stdout = String::from_utf8_lossy(&output.stdout);
    let at_end = stdout
        .lines()
        .find_map(|l| l.strip_prefix("peak RSS "))
        .and_then(|l| l.trim_end_matches(" kB").parse::<u64>().ok());
    let stats = lab.server.stop().unwrap();
    for line in stdout.lines() {
        if let Some(l) = line.split("port reopens ").nth(1) {
            println!("soak: port reopens {l}");
        }
        if let Some(l) = line.split("radio link ").nth(1) {
            println!("soak: radio link {l}");
        }
    }
    let c = read(&out);
    assert_eq!(ks(&c), (0..POINTS).collect::<Vec<_>>());
    assert_whole(&c, &config);
    // The same seed fault-free, for the values.
    let base_dir = dir.path().join("base");
    let base_lab = lab_seeded(&scenario, &base_dir, Faults::none(), seed);
    let base_out = base_dir.join("trajectory.jsonl");
    capture(
        &base_lab.config,
        &request(CaptureKind::Trajectory, base_out.clone(), Some(POINTS)),
    )
    .unwrap();
    base_lab.server.stop().unwrap();
    assert_same_readings(&c, &read(&base_out));
    println!(
        "soak: {POINTS} points in {wall:.1} s ({:.1} points/s); peak RSS {} kB at 200 points, {} kB at {POINTS}; lab injected {} frames lost, {} corrupted, {} duplicates, {} reboots, {} over-currents, {} port drops, {} prisms not found",
        f64::from(POINTS) / wall,
        at_200.unwrap_or(0),
        at_end.unwrap_or(0),
        stats.frames_lost,
        stats.frames_corrupted,
        stats.duplicate_replies,
        stats.reboots,
        stats.tx_faults,
        stats.port_drops,
        stats.no_targets
    );
    let (Some(a), Some(b)) = (at_200, at_end) else {
        panic!("peak RSS not read: {at_200:?} {at_end:?}");
    };
    // Flat: the end's peak within a quarter of the peak at 200 points.
    assert!(
        b * 4 <= a * 5,
        "peak RSS {a} kB at 200 points, {b} kB at {POINTS}"
    );
}
