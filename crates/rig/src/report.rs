//! What the rig prints of its results: the demo's table, the paper's
//! comparison of uncalibrated and calibrated sensors (Section VI) with our
//! figures beside the paper's measured ones, and the summaries of a
//! calibration and of a bound.

pub mod figures;
pub mod page;

use crate::pipeline;
use std::fmt::Write as _;

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub case: String,
    pub rmse_position_m: f64,
    pub rmse_angle_deg: f64,
    /// Points whose fit converged, of all points.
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

/// The table, one line per row, aligned in columns.
pub fn table(title: &str, rows: &[Row]) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "{title}");
    let _ = writeln!(s);
    let _ = writeln!(
        s,
        "{:<44} {:>13} {:>11} {:>11}   paper (measured)",
        "case", "position RMSE", "angle RMSE", "converged"
    );
    let _ = writeln!(s, "{}", "-".repeat(44 + 1 + 13 + 1 + 11 + 1 + 11 + 3 + 18));
    for r in rows {
        if let Some(note) = &r.note {
            let _ = writeln!(s, "{:<44} {note}", r.case);
            continue;
        }
        let conv = r
            .converged
            .map_or("-".to_owned(), |(c, n)| format!("{c}/{n}"));
        let paper = r.paper.map_or("-".to_owned(), |(p, a)| {
            format!("{:.1} cm / {:.1}°", p * 100.0, a)
        });
        let _ = writeln!(
            s,
            "{:<44} {:>13} {:>11} {:>11}   {}",
            r.case,
            cm(r.rmse_position_m),
            deg(r.rmse_angle_deg),
            conv,
            paper
        );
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
    if let Some(b) = bound {
        out += &bound_lines(b);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
