//! What the rig prints of its results: the demo's table, the paper's
//! comparison of uncalibrated and calibrated sensors (Section VI) with our
//! figures beside the paper's measured ones, and the summaries of a
//! calibration and of a bound.

pub mod figures;
pub mod page;

use lab::pipeline;
use std::fmt::Write as _;

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub case: String,
    pub rmse_position_m: f64,
    pub rmse_angle_deg: f64,
    /// Points whose fit converged with a cost that passes its χ² test, of
    /// all points.
    pub converged: Option<(usize, usize)>,
    /// The paper's measured figure for this case, if it reports one.
    pub paper: Option<(f64, f64)>,
    /// In place of the figures, why there are none (a calibration that
    /// refused); the figures are then NaN.
    pub note: Option<String>,
}

impl Row {
    /// A case with figures.
    pub fn figures(
        case: impl Into<String>,
        rmse_position_m: f64,
        rmse_angle_deg: f64,
        converged: Option<(usize, usize)>,
        paper: Option<(f64, f64)>,
    ) -> Self {
        Self {
            case: case.into(),
            rmse_position_m,
            rmse_angle_deg,
            converged,
            paper,
            note: None,
        }
    }

    /// A case without figures, and why.
    pub fn without_figures(case: impl Into<String>, note: impl Into<String>) -> Self {
        Self {
            case: case.into(),
            rmse_position_m: f64::NAN,
            rmse_angle_deg: f64::NAN,
            converged: None,
            paper: None,
            note: Some(note.into()),
        }
    }

    /// A bound's row: figures, no convergence.
    pub fn is_bound(&self) -> bool {
        self.converged.is_none() && self.note.is_none()
    }
}

/// Format position in cm with precision fitting its size.
fn cm(m: f64) -> String {
    let c = m * 100.0;
    if c < 1.0 {
        format!("{c:.4} cm")
    } else {
        format!("{c:.2} cm")
    }
}

fn deg(d: f64) -> String {
    if d < 1.0 {
        format!("{d:.4}°")
    } else {
        format!("{d:.2}°")
    }
}

/// The sentence under the table: what the figures are measured against.
pub const AGAINST_TRUTH: &str = "Errors against the virtual lab's truth; the paper's figures are its measurements in a real office.";

/// A row's figures as printed: position, angle, converged, the paper's.
fn cells(r: &Row) -> [String; 4] {
    let conv = r.converged.map_or("-".into(), |(c, n)| format!("{c}/{n}"));
    let paper = r.paper.map_or("-".into(), |(p, a)| {
        format!("{:.1} cm / {:.1}°", p * 100.0, a)
    });
    [cm(r.rmse_position_m), deg(r.rmse_angle_deg), conv, paper]
}

/// The table, one line per row, aligned in columns.
pub fn table(title: &str, rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{title}");
    let _ = writeln!(s);
    // The cases' column as wide as its longest name, so that no row's
    // figures drift out of their columns.
    let w = rows
        .iter()
        .map(|r| r.case.chars().count())
        .max()
        .unwrap_or(0)
        .max(44);
    let _ = writeln!(
        s,
        "{:<w$} {:>13} {:>11} {:>11}   paper (measured)",
        "case", "position RMSE", "angle RMSE", "χ² passes"
    );
    let _ = writeln!(s, "{}", "-".repeat(w + 1 + 13 + 1 + 11 + 1 + 11 + 3 + 18));
    for r in rows {
        if let Some(note) = &r.note {
            let _ = writeln!(s, "{:<w$} {note}", r.case);
            continue;
        }
        let [p, a, conv, paper] = cells(r);
        let _ = writeln!(s, "{:<w$} {p:>13} {a:>11} {conv:>11}   {paper}", r.case);
    }
    s
}

/// The demo's result as a Markdown section for docs/results.md: the table
/// and the notes under it, no timing and no paths, so that the same command
/// prints the same bytes on every run; `command` is the line that prints it.
pub fn markdown(command: &str, title: &str, rows: &[Row], notes: &[String]) -> String {
    let mut s = format!("## {title}\n\nPrinted by `{command}`.\n\n");
    s += "| case | position RMSE | angle RMSE | χ² passes | paper (measured) |\n";
    s += "|---|--:|--:|--:|---|\n";
    for r in rows {
        let [p, a, conv, paper] = match &r.note {
            Some(note) => [note.clone(), String::new(), String::new(), String::new()],
            None => cells(r),
        };
        let _ = writeln!(s, "| {} | {p} | {a} | {conv} | {paper} |", r.case.trim());
    }
    let _ = writeln!(
        s,
        "\n{AGAINST_TRUTH} \"χ² passes\" counts the poses whose fit converged with a cost that passes a χ² test at the expected noise."
    );
    let lines = notes.iter().flat_map(|n| n.lines());
    let mut lines = lines.filter(|l| !l.trim().is_empty()).peekable();
    s += if lines.peek().is_some() { "\n" } else { "" };
    // A note's indented lines are details of its first line.
    for line in lines {
        let indent = if line.starts_with(' ') { "  " } else { "" };
        let _ = writeln!(s, "{indent}- {}", line.trim());
    }
    s
}

/// The bounds of a summary, one line each, RMS over its poses.
pub fn bound_lines(b: &pipeline::BoundSummary) -> String {
    let mut out = format!(
        "Cramér-Rao bound at the {} poses: position {:.5} cm, angle {:.5}°, {} points\n",
        b.at,
        b.rmse_position_m * 100.0,
        b.rmse_angle_deg,
        b.points
    );
    if let (Some(p), Some(a)) = (b.adc_rmse_position_m, b.adc_rmse_angle_deg) {
        out += &format!(
            "with the ADC's quantisation floor on every coil: position {:.5} cm, angle {:.5}°\n",
            p * 100.0,
            a
        );
    }
    if let (Some(p), Some(a)) = (b.calibrated_rmse_position_m, b.calibrated_rmse_angle_deg) {
        out += &format!(
            "and the calibration's own uncertainty: position {:.5} cm, angle {:.5}°\n",
            p * 100.0,
            a
        );
    }
    out
}

/// What `rig calibrate` prints: the χ² test, how a self-calibration went,
/// the flagged points, each sensor's fit and the bound at the refined poses.
pub fn calibration_summary(
    report: &pipeline::CalibrationReport,
    bound: Option<&pipeline::BoundSummary>,
) -> String {
    let mut out = String::new();
    match (&report.diagnosis, report.consistency) {
        (Some(d), _) => out += &d.to_string(),
        (None, Some((chi2, dof, p))) => {
            out += &format!("χ² {chi2:.1} for {dof:.0} degrees of freedom (p = {p:.3})\n");
        }
        (None, None) => {}
    }
    if let Some(s) = report.self_calibration {
        let start = if s.started_from_anchors {
            "G started from the anchors"
        } else {
            "G started from the field alone"
        };
        out += &format!(
            "{start}; {} round{}; {} anchors with prisms in the fit\n",
            s.rounds,
            if s.rounds == 1 { "" } else { "s" },
            s.anchors_used
        );
    }
    if let Some(g) = &report.room_geometry {
        out += &g.to_string();
    }
    for k in &report.flagged {
        out +=
            &format!("point k={k}: the prisms disagree with the field; its prisms were not used\n");
    }
    for s in &report.file.sensors {
        out += &format!(
            "sensor {:>3}: {} points, cost {:.1}\n",
            s.address, s.points, s.residual
        );
    }
    if report.file.method.as_deref() == Some("paper") {
        out += &paper_verdict(&report.file.sensors);
    }
    if let Some(b) = bound {
        out += &bound_lines(b);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_calibration_says_whether_its_costs_are_what_the_noise_allows() {
        let g = localize::CMatrix3::identity();
        let sensor = |a: u8, cost: f64| {
            calib::SensorCalibration::new(localize::SensorAddress(a), &g, cost, 40)
        };
        // 40 points: 2·cost ~ χ²(183), mean cost 91.5.
        let fine = paper_verdict(&[sensor(1, 90.0), sensor(2, 100.0)]);
        assert!(
            fine.starts_with("each sensor's cost is what the field noise σ allows"),
            "{fine}"
        );
        let bad = paper_verdict(&[sensor(1, 90.0), sensor(2, 915.0)]);
        assert!(
            bad.starts_with("1 of 2 sensors cost more than the field noise σ allows"),
            "{bad}"
        );
        assert!(
            bad.contains("sensor 2 10.0×") && !bad.contains("sensor 1 "),
            "{bad}"
        );
    }

    #[test]
    fn markdown_nests_a_notes_details_and_says_nothing_of_time() {
        let rows = vec![
            Row::figures(
                "joint, recursive",
                0.000_488,
                0.0157,
                Some((100, 100)),
                None,
            ),
            Row::figures("  and its uncertainty", 0.000_517, 0.0162, None, None),
            Row::without_figures("self-calibration", "refused (below)"),
        ];
        let notes = vec!["joint: χ² fails\n  sensor 3 stands out\n".to_owned()];
        let md = markdown("rig demo --markdown", "The experiment", &rows, &notes);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines[0], "## The experiment");
        assert_eq!(lines[2], "Printed by `rig demo --markdown`.");
        assert!(lines.contains(&"| joint, recursive | 0.0488 cm | 0.0157° | 100/100 | - |"));
        assert!(lines.contains(&"| and its uncertainty | 0.0517 cm | 0.0162° | - | - |"));
        assert!(lines.contains(&"| self-calibration | refused (below) |  |  |  |"));
        assert_eq!(
            lines[lines.len() - 2..],
            ["- joint: χ² fails", "  - sensor 3 stands out"]
        );
        assert!(!md.contains("took"));
        // Without notes the section ends with its sentence, one newline.
        let bare = markdown("rig demo --markdown", "The experiment", &rows, &[]);
        assert!(bare.ends_with("expected noise.\n"));
    }

    #[test]
    fn layout_is_pinned() {
        let rows = vec![
            Row {
                case: "uncalibrated, from reference".into(),
                rmse_position_m: 0.4512,
                rmse_angle_deg: 22.1,
                converged: Some((100, 100)),
                paper: Some((0.468, 24.8)),
                note: None,
            },
            Row {
                case: "calibrated, recursive".into(),
                rmse_position_m: 0.0123,
                rmse_angle_deg: 0.71,
                converged: Some((99, 100)),
                paper: Some((0.106, 6.1)),
                note: None,
            },
            Row {
                case: "Cramér-Rao bound".into(),
                rmse_position_m: 0.000_14,
                rmse_angle_deg: 0.0061,
                converged: None,
                paper: None,
                note: None,
            },
            Row::without_figures(
                "self-calibration (no references)",
                "refused: its χ² test failed (see below)",
            ),
        ];
        insta::assert_snapshot!(table("The paper's experiment in the virtual lab", &rows));
    }
}

/// Whether the paper's calibration explains each sensor's data to the
/// noise. A sensor's cost `Σ min_α ‖G·V − H e^{jα}‖²/σ²` over N points is
/// half a χ² of 6N real residuals less the N phases and the 17 real
/// unknowns of G: `2·cost ~ χ²(5N − 17)`, its mean `(5N − 17)/2`.
fn paper_verdict(sensors: &[calib::SensorCalibration]) -> String {
    let tests: Vec<(localize::SensorAddress, f64, f64)> = sensors
        .iter()
        .filter(|s| 5 * s.points > 17)
        .map(|s| {
            let dof = (5 * s.points - 17) as f64;
            (
                s.address,
                s.residual / (dof / 2.0),
                localize::chi2::survival(2.0 * s.residual, dof),
            )
        })
        .collect();
    let failed: Vec<_> = tests.iter().filter(|(_, _, p)| *p < 1e-3).collect();
    if tests.is_empty() {
        return String::new();
    }
    if failed.is_empty() {
        return "each sensor's cost is what the field noise σ allows (χ² test, p ≥ 0.001): the point dipole with one G per sensor explains the data\n".into();
    }
    let worst = failed
        .iter()
        .map(|(a, ratio, _)| format!("sensor {a} {ratio:.1}×"))
        .collect::<Vec<_>>()
        .join(", ");
    format!(
        "{} of {} sensors cost more than the field noise σ allows (χ² test, p < 0.001; cost over its expectation: {worst}): the model does not explain their data to the noise, and a localization with this file will say so at every pose. The paper's method weighs each coil by σ alone; where the ADC's floor is above σ (rig.toml's [node] adc_noise_floor), `--method joint` weighs by it\n",
        failed.len(),
        tests.len()
    )
}

/// A line on stderr as each step of a long run ends, with the time since
/// the run's first step began: the office-real demo and the calibration
/// plan take tens of seconds, and said nothing.
#[derive(Debug)]
pub struct Steps {
    what: &'static str,
}

/// One clock for the process: the demo's captures and its analysis count
/// from the same start.
static STARTED: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();

impl Steps {
    pub fn new(what: &'static str) -> Self {
        STARTED.get_or_init(std::time::Instant::now);
        Self { what }
    }

    /// Before a step that may take long on its own.
    pub fn start(&self, step: impl std::fmt::Display) {
        self.done(format_args!("{step}…"));
    }

    pub fn done(&self, step: impl std::fmt::Display) {
        eprintln!(
            "{}: {step} ({:.1} s)",
            self.what,
            STARTED
                .get_or_init(std::time::Instant::now)
                .elapsed()
                .as_secs_f64()
        );
    }
}
