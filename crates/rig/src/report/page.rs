//! `rig report`: one self-contained HTML page of a demo's or a capture's
//! folder, with the paper's figures (Figs. 10-13: the trajectory from
//! above and from the side with the estimates, the error along it and its
//! distribution) next to the table of the same numbers, each sensor's
//! calibration cost and a map of the Cramér-Rao bound over a slice.
//!
//! Every figure and the table are drawn from one [`Page`], so what a figure
//! shows is what the table says.

use super::figures::{self, BoundMap, Residuals, RoomView, Series};
use anyhow::{Context, Result};
use calib::CalibrationFile;
use lab::config::RigConfig;
use localize::metrics::{angle_error_rad, position_error_m, rms};
use localize::truth::Truth;
use localize::{Pose, poses_csv};
use nalgebra::Vector3;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// One method's row of the table, from the same errors its figures show.
#[derive(Debug, Clone, PartialEq)]
pub struct Method {
    pub series: Series,
    pub angle_errors_deg: Vec<f64>,
    pub converged: usize,
}

impl Method {
    pub fn rmse_position_cm(&self) -> f64 {
        rms(&self.errors_cm())
    }

    pub fn rmse_angle_deg(&self) -> f64 {
        rms(&self.angle_errors_deg)
    }

    pub fn errors_cm(&self) -> Vec<f64> {
        self.series.errors_cm.iter().map(|x| x.1).collect()
    }

    fn median_cm(&self) -> f64 {
        let mut v = self.errors_cm();
        v.sort_by(f64::total_cmp);
        match v.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => v[n / 2],
            n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        }
    }

    fn max_cm(&self) -> f64 {
        self.errors_cm().into_iter().fold(0.0, f64::max)
    }
}

/// A bound's row of the table: name, RMS position (cm) and angle (°).
#[derive(Debug, Clone, PartialEq)]
pub struct BoundRow {
    pub name: String,
    pub position_cm: f64,
    pub angle_deg: f64,
}

/// Everything the page shows.
#[derive(Debug, Clone, PartialEq)]
pub struct Page {
    pub title: String,
    pub against: String,
    pub room_m: [f64; 3],
    pub sensors_m: Vec<[f64; 3]>,
    pub calibration_m: Vec<[f64; 3]>,
    pub trajectory_m: Vec<[f64; 3]>,
    pub methods: Vec<Method>,
    pub bounds: Vec<BoundRow>,
    /// The bound at each point of one method's estimates, `(k, cm)`, and its name.
    pub band: Vec<(u32, f64)>,
    pub band_name: String,
    pub residuals: Vec<Residuals>,
    pub map: Option<BoundMap>,
    /// What the folder's calibrations say of the room where none holds a
    /// room model; `None` where no calibration file is there.
    pub room_model: Option<String>,
    /// The room-aware calibration's estimates, where the folder has one.
    pub room_estimates: Option<RoomEstimates>,
    pub files: Vec<String>,
}

/// A room-aware calibration's estimates as the page shows them.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomEstimates {
    pub file: String,
    pub method: String,
    pub sensors: Vec<RoomSensorRow>,
    /// Each conductor's plane, side, depth p and its σ, as the file has it.
    pub conductors: Vec<calib::file::ConductorCalibration>,
}

/// One sensor's geometry as a room-aware calibration estimated it; `None`
/// where the calibration held it (the survey, concentric coils).
#[derive(Debug, Clone, PartialEq)]
pub struct RoomSensorRow {
    pub address: u8,
    /// The estimated position less the survey, and its σ, mm.
    pub correction_mm: Option<([f64; 3], [f64; 3])>,
    /// Each coil's centre in the body frame and the largest σ, mm; whether
    /// that σ is of the centres themselves (from the file's covariance) or
    /// of the offsets alone.
    pub offsets_mm: Option<([[f64; 3]; 3], f64, bool)>,
}

/// The largest σ of a coordinate of sensor `eta`'s coil centres
/// `δ + R·o_i` from the room covariance.
fn largest_centre_sigma_m(
    cov: &nalgebra::DMatrix<f64>,
    eta: usize,
    r: &nalgebra::Matrix3<f64>,
) -> f64 {
    use calib::joint::{centres_covariance, geometry_block};
    let c = centres_covariance(&geometry_block(cov, eta), r);
    c.diagonal()
        .iter()
        .map(|v| v.max(0.0).sqrt())
        .fold(0.0, f64::max)
}

impl RoomEstimates {
    /// From `cal` where it holds a room model (conductors, positions or
    /// offsets); `config` gives the surveyed positions.
    fn from_file(file: &str, cal: &CalibrationFile, config: &RigConfig) -> Option<Self> {
        if !cal.holds_room_estimates() {
            return None;
        }
        let mm = |v: [f64; 3]| v.map(|x| x * 1e3);
        let covariance = cal.room_covariance();
        let sensors = cal
            .sensors
            .iter()
            .enumerate()
            .map(|(eta, s)| {
                let configured = config.sensor(s.address);
                let surveyed = configured.map(|c| c.position());
                let rotation = configured
                    .map(|c| localize::rotation::sensor_rotation_from_deg(c.rotation_deg));
                RoomSensorRow {
                    address: s.address.0,
                    correction_mm: s.position_m.zip(surveyed).map(|(p, r)| {
                        let d = Vector3::from(p) - r;
                        (
                            mm(d.into()),
                            mm(s.position_sigma_m.unwrap_or([f64::NAN; 3])),
                        )
                    }),
                    offsets_mm: s.coil_offsets_m.map(|o| {
                        // Each coil centre's own σ where the file keeps the
                        // covariance, else the offsets' (which hold the split).
                        let centres = covariance
                            .as_ref()
                            .zip(rotation)
                            .map(|(c, r)| largest_centre_sigma_m(c, eta, r.matrix()));
                        let largest = centres.unwrap_or_else(|| {
                            s.coil_offsets_sigma_m.map_or(f64::NAN, |sig| {
                                sig.concat().into_iter().fold(0.0, f64::max)
                            })
                        });
                        (o.map(mm), largest * 1e3, centres.is_some())
                    }),
                }
            })
            .collect();
        let conductors = cal.conductors.clone();
        Some(Self {
            file: file.to_owned(),
            method: cal.method.clone().unwrap_or_else(|| "unnamed".into()),
            sensors,
            conductors,
        })
    }

    fn html(&self) -> String {
        let mut s = format!(
            "<p>{} (method {}): each sensor's position less the survey and its coils' centres in the body frame, mm; what the calibration held is marked so. The field fixes each coil's centre: its σ is the centre's own where the file keeps the covariance; a correction's σ, and an offset's where marked so, also hold how a centre splits between them, which only the priors fix, and are wider.</p>\n<table id=\"room-sensors\">\n<tr><th>sensor</th><th>position − survey</th><th>σ</th><th>x coil</th><th>y coil</th><th>z coil</th><th>largest σ of a centre</th></tr>\n",
            escape(&self.file),
            escape(&self.method)
        );
        let v = |x: [f64; 3]| format!("{:.2}, {:.2}, {:.2}", x[0], x[1], x[2]);
        for r in &self.sensors {
            let (corr, sigma) = r.correction_mm.map_or_else(
                || ("the survey (held)".to_owned(), "-".to_owned()),
                |(d, sg)| (v(d), v(sg)),
            );
            let coils = r.offsets_mm.map_or_else(
                || {
                    (
                        vec!["concentric (held)".to_owned(), "-".into(), "-".into()],
                        "-".to_owned(),
                    )
                },
                |(o, sg, centre)| {
                    let which = if centre { "" } else { " (offset)" };
                    (o.iter().map(|c| v(*c)).collect(), format!("{sg:.2}{which}"))
                },
            );
            let _ = writeln!(
                s,
                "<tr><td>{}</td><td>{corr}</td><td>{sigma}</td><td>{}</td><td>{}</td><td>{}</td><td>{}</td></tr>",
                r.address, coils.0[0], coils.0[1], coils.0[2], coils.1
            );
        }
        s += "</table>\n";
        if !self.conductors.is_empty() {
            s += "<table id=\"room-conductors\">\n<tr><th>conductor</th><th>p (m)</th><th>σ (m)</th></tr>\n";
            for c in &self.conductors {
                let (z, side, p) = (c.plane_z_m, format!("{:?}", c.side).to_lowercase(), c.p_m);
                let sg = c
                    .p_sigma_m
                    .map_or("-".to_owned(), |x| format!("{:.4}, {:.4}", x[0], x[1]));
                let _ = writeln!(
                    s,
                    "<tr><td>{side} z = {z:.3} m</td><td>{:.4} {} {:.4}j</td><td>{sg}</td></tr>",
                    p[0],
                    if p[1] < 0.0 { "−" } else { "+" },
                    p[1].abs()
                );
            }
            s += "</table>\n";
        }
        s
    }
}

/// The demo's poses files in the order of its table, with their names.
const KNOWN: [(&str, &str); 10] = [
    ("uncalibrated.reference", "uncalibrated, from reference"),
    ("uncalibrated.recursive", "uncalibrated, recursive"),
    ("paper.recursive", "paper's calibration, recursive"),
    ("paper.reference", "paper's calibration, from reference"),
    ("joint.recursive", "joint calibration, recursive"),
    ("joint.reference", "joint calibration, from reference"),
    (
        "self.recursive",
        "self-calibration (no references), recursive",
    ),
    (
        "room.reference",
        "room-aware joint calibration, from reference",
    ),
    (
        "self.room.recursive",
        "room-aware self-calibration (no references), recursive",
    ),
    (
        "oracle.reference",
        "oracle (the lab's truth, room model), from reference",
    ),
];

/// The calibration files a demo writes, with their names.
const CALIBRATIONS: [(&str, &str); 5] = [
    ("calibration.paper.toml", "paper's calibration"),
    ("calibration.toml", "joint calibration"),
    ("calibration.self.toml", "self-calibration"),
    ("calibration.room.toml", "room-aware joint calibration"),
    ("calibration.self.room.toml", "room-aware self-calibration"),
];

fn point(p: &Pose) -> [f64; 3] {
    p.position_m.into()
}

/// The poses files of `dir`, the demo's first in its order.
fn poses_files(dir: &Path) -> Result<Vec<(String, PathBuf)>> {
    let mut found: Vec<(usize, String, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).with_context(|| format!("cannot read {}", dir.display()))? {
        let path = entry?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
            continue;
        };
        let Some(stem) = name.strip_suffix(".csv") else {
            continue;
        };
        if !(stem == "poses" || stem.starts_with("poses.")) {
            continue;
        }
        let key = stem.strip_prefix("poses.").unwrap_or(stem);
        let (rank, label) = KNOWN
            .iter()
            .position(|(k, _)| *k == key)
            .map_or((KNOWN.len(), key.replace('.', ", ")), |i| {
                (i, KNOWN[i].1.to_owned())
            });
        found.push((rank, label, path));
    }
    found.sort_by(|a, b| (a.0, &a.1).cmp(&(b.0, &b.1)));
    Ok(found.into_iter().map(|(_, l, p)| (l, p)).collect())
}

impl Page {
    /// Read a demo's or a capture's folder: rig.toml, trajectory.jsonl,
    /// and what it has of the truth, the calibrations and the poses files.
    pub fn from_dir(dir: &Path) -> Result<Self> {
        let config = RigConfig::read(&dir.join("rig.toml"))?;
        let traj_path = dir.join("trajectory.jsonl");
        let traj = crate::inputs::read_capture(&traj_path)?;
        let truth_path = dir.join("trajectory.truth.json");
        let truth = truth_path
            .exists()
            .then(|| Truth::read(&truth_path))
            .transpose()?;
        let refs = lab::pipeline::reference_poses(&traj, truth.as_ref())?;
        let mut files = vec!["rig.toml".to_owned(), "trajectory.jsonl".to_owned()];
        if truth.is_some() {
            files.push("trajectory.truth.json".into());
        }

        let mut methods = Vec::new();
        let mut band = Vec::new();
        let mut band_name = String::new();
        for (name, path) in poses_files(dir)? {
            let rows = poses_csv::read(&path)?;
            let mut errors = Vec::new();
            let mut angles = Vec::new();
            let mut positions = Vec::new();
            let mut converged = 0;
            let mut bounds = Vec::new();
            for (k, reference) in &refs {
                let row = rows
                    .iter()
                    .find(|r| r.k == *k)
                    .with_context(|| format!("{}: no pose for point k={k}", path.display()))?;
                errors.push((*k, position_error_m(&row.pose, reference) * 100.0));
                angles.push(angle_error_rad(&row.pose, reference).to_degrees());
                positions.push(point(&row.pose));
                converged += usize::from(row.converged);
                bounds.push((*k, row.bound_position_m * 100.0));
            }
            if band.is_empty() || name == "joint calibration, recursive" {
                band = bounds;
                band_name = format!("bound at the estimates of {name}");
            }
            files.push(
                path.file_name()
                    .unwrap_or_default()
                    .to_string_lossy()
                    .into_owned(),
            );
            methods.push(Method {
                series: Series {
                    name,
                    positions_m: positions,
                    errors_cm: errors,
                },
                angle_errors_deg: angles,
                converged,
            });
        }

        let mut residuals = Vec::new();
        let mut joint = None;
        let mut room_model = None;
        let mut room_estimates = None;
        let mut room_bound = None;
        for (file, name) in CALIBRATIONS {
            let path = dir.join(file);
            if !path.exists() {
                continue;
            }
            let cal = CalibrationFile::read(&path)?;
            residuals.push(Residuals {
                method: name.to_owned(),
                costs: cal
                    .sensors
                    .iter()
                    .map(|s| (s.address.0, s.residual))
                    .collect(),
            });
            files.push(file.to_owned());
            if room_estimates.is_none() {
                room_estimates = RoomEstimates::from_file(file, &cal, &config);
                if room_estimates.is_some() {
                    room_bound = lab::pipeline::room_bound(&config, &traj, truth.as_ref(), &cal)?;
                }
            }
            if file == "calibration.toml" {
                room_model = Some(format!(
                    "{file} (method {}) holds no room model: no offsets or conductors to show",
                    cal.method.as_deref().unwrap_or("unnamed")
                ));
                joint = Some(cal);
            }
        }

        let mut bounds = Vec::new();
        let b = lab::pipeline::bound(&config, &traj, truth.as_ref(), joint.as_ref())?;
        bounds.push(BoundRow {
            name: "Cramér-Rao bound (field noise σ)".into(),
            position_cm: b.rmse_position_m * 100.0,
            angle_deg: b.rmse_angle_deg,
        });
        if let (Some(p), Some(a)) = (b.adc_rmse_position_m, b.adc_rmse_angle_deg) {
            bounds.push(BoundRow {
                name: "bound with the ADC floor".into(),
                position_cm: p * 100.0,
                angle_deg: a,
            });
        }
        if let (Some(p), Some(a)) = (b.calibrated_rmse_position_m, b.calibrated_rmse_angle_deg) {
            bounds.push(BoundRow {
                name: "  and the joint G's uncertainty".into(),
                position_cm: p * 100.0,
                angle_deg: a,
            });
        }
        if let (Some(b), Some(r)) = (&room_bound, &room_estimates) {
            let rows = [
                (
                    format!("bound with the ADC floor, room model of {}", r.file),
                    b.adc_rmse_position_m,
                    b.adc_rmse_angle_deg,
                ),
                (
                    "  and that calibration's uncertainty".to_owned(),
                    b.calibrated_rmse_position_m,
                    b.calibrated_rmse_angle_deg,
                ),
            ];
            for (name, p, a) in rows {
                if let (Some(p), Some(a)) = (p, a) {
                    bounds.push(BoundRow {
                        name,
                        position_cm: p * 100.0,
                        angle_deg: a,
                    });
                }
            }
        }

        let cal_path = dir.join("calibration.jsonl");
        let cal_truth_path = dir.join("calibration.truth.json");
        let calibration_m: Vec<[f64; 3]> = if cal_truth_path.exists() {
            files.push("calibration.truth.json".into());
            Truth::read(&cal_truth_path)?
                .points
                .iter()
                .map(|p| p.position_m)
                .collect()
        } else if cal_path.exists() {
            crate::inputs::read_capture(&cal_path)?
                .records
                .iter()
                .filter_map(|r| r.reference.as_ref().map(|x| point(&x.pose())))
                .collect()
        } else {
            joint
                .as_ref()
                .map(|c| c.poses.iter().map(|p| p.position_m).collect())
                .unwrap_or_default()
        };
        if cal_path.exists() {
            files.push("calibration.jsonl".into());
        }

        let trajectory_m: Vec<[f64; 3]> = refs.iter().map(|(_, p)| point(p)).collect();
        let sensors_m: Vec<[f64; 3]> = config.sensors.iter().map(|s| s.position_m).collect();
        let z = trajectory_m.iter().map(|p| p[2]).sum::<f64>() / trajectory_m.len().max(1) as f64;
        let step = 0.25;
        let positions: Vec<Vector3<f64>> = config.sensors.iter().map(|s| s.position()).collect();
        let map = BoundMap {
            title: "Cramér-Rao bound (field noise σ)".into(),
            room_m: config.room.size_m,
            z_m: z,
            step_m: step,
            cells: localize::design::bound_map(
                &positions,
                Vector3::from(config.room.size_m),
                z,
                step,
                config.moment_am2,
                config.sigma_a_per_m(),
            ),
            sensors_m: sensors_m.clone(),
        };
        files.sort();
        files.dedup();
        Ok(Page {
            title: format!("Report of {}", dir.display()),
            against: if truth.is_some() {
                "the virtual lab's truth"
            } else {
                "the capture's references"
            }
            .into(),
            room_m: config.room.size_m,
            sensors_m,
            calibration_m,
            trajectory_m,
            methods,
            bounds,
            band,
            band_name,
            residuals,
            map: Some(map),
            room_model,
            room_estimates,
            files,
        })
    }

    /// The figures, in the page's order: `(id, caption, svg)`.
    pub fn figures(&self) -> Result<Vec<(&'static str, String, String)>, figures::FigureError> {
        let series: Vec<Series> = self.methods.iter().map(|m| m.series.clone()).collect();
        let view = RoomView {
            room_m: self.room_m,
            sensors_m: &self.sensors_m,
            calibration_m: &self.calibration_m,
            trajectory_m: &self.trajectory_m,
            series: &series,
        };
        let mut out = vec![
            (
                "top",
                "The room from above: sensors (triangles), calibration poses (crosses), the trajectory and every method's estimates (cf. the paper's Fig. 10).".to_owned(),
                figures::room_view(&view, (0, 1))?,
            ),
            (
                "side",
                "The room from the side (cf. Fig. 11).".to_owned(),
                figures::room_view(&view, (0, 2))?,
            ),
            (
                "error",
                format!(
                    "Position error at each point against {}, the grey band up to the {} (cf. Fig. 12).",
                    self.against, self.band_name
                ),
                figures::error_per_point(&series, &self.band, &self.band_name)?,
            ),
            (
                "cdf",
                "The share of points within each error (cf. Fig. 13).".to_owned(),
                figures::error_cdf(&series)?,
            ),
        ];
        if !self.residuals.is_empty() {
            out.push((
                "residuals",
                "Each sensor's calibration cost; with the model right it is about its degrees of freedom.".to_owned(),
                figures::calibration_residuals(&self.residuals)?,
            ));
        }
        if let Some(map) = &self.map {
            out.push((
                "map",
                "The Cramér-Rao bound of the position over a horizontal slice at the trajectory's mean height, RMS over TX normals along x, y and z; sensors in red.".to_owned(),
                figures::bound_map(map)?,
            ));
        }
        Ok(out)
    }

    /// The whole page.
    pub fn html(&self) -> Result<String, figures::FigureError> {
        let mut s = String::new();
        let _ = write!(
            s,
            "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{}</title>\n<style>{STYLE}</style>\n</head>\n<body>\n<h1>{}</h1>\n",
            escape(&self.title),
            escape(&self.title)
        );
        let _ = writeln!(
            s,
            "<p>Errors against {}. Files: {}.</p>",
            escape(&self.against),
            escape(&self.files.join(", "))
        );
        s += "<table id=\"results\">\n<tr><th>case</th><th>position RMSE (cm)</th><th>angle RMSE (°)</th><th>median (cm)</th><th>max (cm)</th><th>χ² passes</th></tr>\n";
        for m in &self.methods {
            let c = figures::colour_of(&m.series.name);
            let _ = writeln!(
                s,
                "<tr data-case=\"{}\"><td><span class=\"key\" style=\"background:#{:02x}{:02x}{:02x}\"></span>{}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td><td>{:.4}</td><td>{}/{}</td></tr>",
                escape(&m.series.name),
                c.0,
                c.1,
                c.2,
                escape(&m.series.name),
                m.rmse_position_cm(),
                m.rmse_angle_deg(),
                m.median_cm(),
                m.max_cm(),
                m.converged,
                m.series.errors_cm.len()
            );
        }
        for b in &self.bounds {
            let _ = writeln!(
                s,
                "<tr class=\"bound\"><td>{}</td><td>{:.4}</td><td>{:.4}</td><td>-</td><td>-</td><td>-</td></tr>",
                escape(b.name.trim()),
                b.position_cm,
                b.angle_deg
            );
        }
        s += "</table>\n";
        for (id, caption, svg) in self.figures()? {
            let _ = writeln!(
                s,
                "<figure id=\"{id}\">\n{}\n<figcaption>{}</figcaption>\n</figure>",
                strip_xml_declaration(&svg),
                escape(&caption)
            );
        }
        s += "<h2>Room model</h2>\n";
        match &self.room_estimates {
            Some(r) => s += &r.html(),
            None => {
                let _ = writeln!(
                    s,
                    "<p id=\"room-model\">{}</p>",
                    escape(
                        self.room_model
                            .as_deref()
                            .unwrap_or("no calibration file in this folder")
                    )
                );
            }
        }
        let _ = write!(s, "<script>{SCRIPT}</script>\n</body>\n</html>\n");
        Ok(s)
    }
}

const STYLE: &str = "body{font-family:sans-serif;max-width:760px;margin:1em auto;color:#222}\
table{border-collapse:collapse;font-size:13px;margin:1em 0}\
td,th{border-bottom:1px solid #ddd;padding:3px 8px;text-align:right}\
td:first-child,th:first-child{text-align:left}\
tr.bound td{color:#555;font-style:italic}\
.key{display:inline-block;width:10px;height:10px;margin-right:6px}\
figure{margin:1.5em 0}figcaption{font-size:13px;color:#444}";

/// Counts, in the browser, the marks of each figure that have an extent,
/// so that a test can see each figure drew its data.
const SCRIPT: &str = "document.querySelectorAll('figure').forEach(function(f){\
['circle','polyline','polygon','rect','path'].forEach(function(t){var n=0;\
f.querySelectorAll('svg '+t).forEach(function(e){var b=e.getBBox();if(b.width>0||b.height>0)n++;});\
f.setAttribute('data-'+t+'s',n);});});";

fn strip_xml_declaration(svg: &str) -> &str {
    match svg.find("<svg") {
        Some(i) => &svg[i..],
        None => svg,
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Write `DIR/report.html` and return its path.
pub fn write_report(dir: &Path) -> Result<PathBuf> {
    let page = Page::from_dir(dir)?;
    let path = dir.join("report.html");
    std::fs::write(&path, page.html()?)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

#[cfg(test)]
mod tests;
