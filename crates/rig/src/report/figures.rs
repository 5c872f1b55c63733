//! The report's figures as SVG, drawn with plotters' SVG backend (text as
//! SVG `<text>`, so no font file is read): the room seen from above and
//! from the side (the paper's Figs. 10-11), the error along the trajectory
//! with the bound as a band (Fig. 12), the error CDF of each method
//! (Fig. 13), each sensor's calibration cost and a map of the bound.

use plotters::prelude::*;

/// Why a figure could not be drawn.
#[derive(Debug, thiserror::Error)]
#[error("cannot draw the figure {figure}: {message}")]
pub struct FigureError {
    pub figure: &'static str,
    pub message: String,
}

/// A case's colour by what it is, so that a case has one colour in every
/// figure and in the table, and no two methods share one: the method's
/// hue, recursive; a lighter one from reference.
pub fn colour_of(case: &str) -> RGBColor {
    let n = case.to_lowercase();
    let has = |w: &str| n.contains(w);
    let hue = if has("oracle") {
        RGBColor(40, 40, 40)
    } else if has("uncalibrated") {
        RGBColor(228, 26, 28)
    } else if has("paper") {
        RGBColor(255, 127, 0)
    } else if has("room") && has("self") {
        RGBColor(166, 86, 40)
    } else if has("room") {
        RGBColor(152, 78, 163)
    } else if has("self") {
        RGBColor(77, 175, 74)
    } else if has("joint") {
        RGBColor(55, 126, 184)
    } else {
        RGBColor(247, 129, 191)
    };
    if has("from reference") {
        let light = |c: u8| c + (255 - c) / 2;
        RGBColor(light(hue.0), light(hue.1), light(hue.2))
    } else {
        hue
    }
}

const W: u32 = 720;
const H: u32 = 440;
const FONT: (&str, u32) = ("sans-serif", 14);
const CAPTION: (&str, u32) = ("sans-serif", 17);

/// One method's estimates and errors along the trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    /// Estimated positions, m, in point order.
    pub positions_m: Vec<[f64; 3]>,
    /// `(k, position error in cm)` per point.
    pub errors_cm: Vec<(u32, f64)>,
}

/// What the room views show.
#[derive(Debug, Clone, PartialEq)]
pub struct RoomView<'a> {
    pub room_m: [f64; 3],
    pub sensors_m: &'a [[f64; 3]],
    pub calibration_m: &'a [[f64; 3]],
    pub trajectory_m: &'a [[f64; 3]],
    pub series: &'a [Series],
}

fn fail(figure: &'static str) -> impl Fn(String) -> FigureError {
    move |message| FigureError { figure, message }
}

/// Draw into an SVG string; `draw` gets the root area.
fn svg(
    figure: &'static str,
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, plotters::coord::Shift>) -> Result<(), String>,
) -> Result<String, FigureError> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, (W, H)).into_drawing_area();
        root.fill(&WHITE)
            .map_err(|e| format!("{e:?}"))
            .map_err(fail(figure))?;
        draw(&root).map_err(fail(figure))?;
        root.present()
            .map_err(|e| format!("{e:?}"))
            .map_err(fail(figure))?;
    }
    Ok(out)
}

fn e<T: std::fmt::Debug>(x: T) -> String {
    format!("{x:?}")
}

/// A chart on `area` with its caption, as every figure has it; `y_labels`
/// is the width of the y axis' labels, px.
fn chart_on<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, plotters::coord::Shift>,
    caption: impl AsRef<str>,
    y_labels: u32,
) -> ChartBuilder<'a, 'static, SVGBackend<'b>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .caption(caption, CAPTION)
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(y_labels);
    builder
}

/// The legend of the series drawn, inside the plot at `position`.
fn legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 11))
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(180, 180, 180))
        .position(position)
        .draw()
        .map_err(e)
}

/// A line's legend key in `c`.
fn line_key(c: RGBColor) -> impl Fn((i32, i32)) -> PathElement<(i32, i32)> {
    move |(x, y)| PathElement::new(vec![(x, y), (x + 14, y)], c)
}

/// Width of the legend column beside the room views, px.
const LEGEND_W: u32 = 200;

/// A legend key.
#[derive(Debug, Clone, Copy)]
enum Key {
    Dot(RGBColor),
    Line(RGBColor),
    Cross(RGBColor),
    Triangle,
}

/// Split `text` into lines of at most `width` characters at spaces (a
/// longer word stays whole).
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    let mut line = String::new();
    for word in text.split(' ') {
        if !line.is_empty() && line.chars().count() + 1 + word.chars().count() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// The legend in its own column beside the plot, so that no key hides a
/// point: the room views are full of data up to their edges, and every
/// corner holds a sensor.
fn side_legend(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    entries: &[(String, Key)],
    top: i32,
) -> Result<(), String> {
    const LINE: i32 = 13;
    let font = ("sans-serif", 11).into_font().color(&BLACK);
    let mut y = top;
    for (name, key) in entries {
        let lines = wrap(name, 30);
        let (x, cy) = (10, y + LINE / 2);
        match *key {
            Key::Dot(c) => area.draw(&Circle::new((x, cy), 3, c.filled())),
            Key::Line(c) => area.draw(&PathElement::new(vec![(x - 7, cy), (x + 7, cy)], c)),
            Key::Cross(c) => area.draw(&Cross::new((x, cy), 4, c)),
            Key::Triangle => area.draw(&TriangleMarker::new((x, cy), 5, BLACK.filled())),
        }
        .map_err(e)?;
        for (i, l) in lines.iter().enumerate() {
            area.draw(&Text::new(
                l.clone(),
                (24, y + LINE * i as i32),
                font.clone(),
            ))
            .map_err(e)?;
        }
        y += LINE * lines.len() as i32 + 6;
    }
    Ok(())
}

/// The room from above (`axes = (0, 1)`) or from the side (`(0, 2)`).
pub fn room_view(view: &RoomView<'_>, axes: (usize, usize)) -> Result<String, FigureError> {
    let (a, b) = axes;
    let name = ["x", "y", "z"];
    let figure = if b == 1 { "top view" } else { "side view" };
    svg(figure, |root| {
        let (plot, side) = root.split_horizontally(W - LEGEND_W);
        let mut chart = chart_on(
            &plot,
            format!(
                "The room {} ({}–{})",
                if b == 1 {
                    "from above"
                } else {
                    "from the side"
                },
                name[a],
                name[b]
            ),
            45,
        )
        .build_cartesian_2d(0.0..view.room_m[a], 0.0..view.room_m[b])
        .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc(format!("{} (m)", name[a]))
            .y_desc(format!("{} (m)", name[b]))
            .label_style(FONT)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let p = |q: &[f64; 3]| (q[a], q[b]);
        let mut keys: Vec<(String, Key)> = Vec::new();
        for s in view.series {
            let c = colour_of(&s.name);
            chart
                .draw_series(
                    s.positions_m
                        .iter()
                        .map(|q| Circle::new(p(q), 2, c.filled())),
                )
                .map_err(e)?;
            keys.push((s.name.clone(), Key::Dot(c)));
        }
        chart
            .draw_series(LineSeries::new(
                view.trajectory_m.iter().map(p),
                BLACK.stroke_width(1),
            ))
            .map_err(e)?;
        keys.push(("trajectory (truth)".into(), Key::Line(BLACK)));
        let grey = RGBColor(60, 60, 60);
        chart
            .draw_series(
                view.calibration_m
                    .iter()
                    .map(|q| Cross::new(p(q), 4, grey.stroke_width(1))),
            )
            .map_err(e)?;
        keys.push(("calibration poses".into(), Key::Cross(grey)));
        chart
            .draw_series(
                view.sensors_m
                    .iter()
                    .map(|q| TriangleMarker::new(p(q), 7, BLACK.filled())),
            )
            .map_err(e)?;
        keys.push(("sensors".into(), Key::Triangle));
        // Level with the top of the plot area, below the caption.
        side_legend(&side, &keys, 40)
    })
}

fn log_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite() && *v > 0.0)
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo.is_finite() && hi > 0.0 {
        (lo / 2.0, hi * 2.0)
    } else {
        (1e-3, 1.0)
    }
}

fn number(v: f64) -> String {
    if v >= 1.0 {
        format!("{v:.0}")
    } else {
        let digits = (-v.log10()).ceil().max(1.0) as usize;
        format!("{v:.digits$}")
    }
}

/// The position error at each point, one line per method, with the bound
/// (`(k, cm)`) as a band from the axis up to it.
pub fn error_per_point(
    series: &[Series],
    bound_cm: &[(u32, f64)],
    bound_name: &str,
) -> Result<String, FigureError> {
    svg("error per point", |root| {
        let (lo, hi) = log_range(
            series
                .iter()
                .flat_map(|s| s.errors_cm.iter().map(|x| x.1))
                .chain(bound_cm.iter().map(|x| x.1)),
        );
        let kmax = series
            .iter()
            .flat_map(|s| s.errors_cm.iter().map(|x| x.0))
            .chain(bound_cm.iter().map(|x| x.0))
            .max()
            .unwrap_or(1)
            .max(1);
        let mut chart = chart_on(root, "Position error along the trajectory", 55)
            .build_cartesian_2d(0.0..f64::from(kmax), (lo..hi).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("point k")
            .y_desc("position error (cm)")
            .y_label_formatter(&|v| number(*v))
            .label_style(FONT)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        if !bound_cm.is_empty() {
            let band = RGBColor(120, 120, 120).mix(0.25);
            let mut outline: Vec<(f64, f64)> = bound_cm
                .iter()
                .map(|(k, b)| (f64::from(*k), b.max(lo)))
                .collect();
            outline.push((f64::from(bound_cm[bound_cm.len() - 1].0), lo));
            outline.push((f64::from(bound_cm[0].0), lo));
            chart
                .draw_series(std::iter::once(Polygon::new(outline, band.filled())))
                .map_err(e)?
                .label(bound_name.to_owned())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], band.filled()));
        }
        for s in series {
            let c = colour_of(&s.name);
            chart
                .draw_series(LineSeries::new(
                    s.errors_cm.iter().map(|(k, v)| (f64::from(*k), v.max(lo))),
                    c.stroke_width(1),
                ))
                .map_err(e)?
                .label(s.name.clone())
                .legend(line_key(c));
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

/// The empirical CDF of each method's position error.
pub fn error_cdf(series: &[Series]) -> Result<String, FigureError> {
    svg("error CDF", |root| {
        let (lo, hi) = log_range(series.iter().flat_map(|s| s.errors_cm.iter().map(|x| x.1)));
        let mut chart = chart_on(root, "Distribution of the position error", 45)
            .build_cartesian_2d((lo..hi).log_scale(), 0.0..1.0)
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("position error (cm)")
            .y_desc("fraction of points")
            .x_label_formatter(&|v| number(*v))
            .label_style(FONT)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        for s in series {
            let c = colour_of(&s.name);
            let mut v: Vec<f64> = s.errors_cm.iter().map(|x| x.1.max(lo)).collect();
            v.sort_by(f64::total_cmp);
            let n = v.len() as f64;
            let mut steps = Vec::with_capacity(2 * v.len());
            for (j, x) in v.iter().enumerate() {
                steps.push((*x, j as f64 / n));
                steps.push((*x, (j + 1) as f64 / n));
            }
            chart
                .draw_series(LineSeries::new(steps, c.stroke_width(2)))
                .map_err(e)?
                .label(s.name.clone())
                .legend(line_key(c));
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)
    })
}

/// One calibration's cost per sensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Residuals {
    pub method: String,
    /// `(address, cost)` per sensor.
    pub costs: Vec<(u8, f64)>,
}

/// Each sensor's calibration cost, one bar per calibration.
pub fn calibration_residuals(cals: &[Residuals]) -> Result<String, FigureError> {
    svg("calibration residuals", |root| {
        let addresses: Vec<u8> = cals
            .first()
            .map(|c| c.costs.iter().map(|x| x.0).collect())
            .unwrap_or_default();
        let n = addresses.len().max(1);
        let (lo, hi) = log_range(cals.iter().flat_map(|c| c.costs.iter().map(|x| x.1)));
        let mut chart = chart_on(root, "Each sensor's calibration cost Σ‖GV − H·eʲᵅ‖²/σ²", 55)
            .build_cartesian_2d(-0.5..n as f64 - 0.5, (lo..hi).log_scale())
            .map_err(e)?;
        let labels = addresses.clone();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n)
            .x_label_formatter(&|v| {
                let i = v.round();
                labels
                    .get(i.max(0.0) as usize)
                    .filter(|_| (v - i).abs() < 0.01 && i >= 0.0)
                    .map(|a| format!("sensor {a}"))
                    .unwrap_or_default()
            })
            .y_desc("cost")
            .y_label_formatter(&|v| number(*v))
            .label_style(FONT)
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(e)?;
        let width = 0.8 / cals.len().max(1) as f64;
        for (m, cal) in cals.iter().enumerate() {
            let c = colour_of(&cal.method);
            chart
                .draw_series(cal.costs.iter().filter_map(|(a, v)| {
                    let i = addresses.iter().position(|x| x == a)? as f64;
                    let x0 = i - 0.4 + width * m as f64;
                    Some(Rectangle::new(
                        [(x0, lo), (x0 + width, v.max(lo))],
                        c.filled(),
                    ))
                }))
                .map_err(e)?
                .label(cal.method.clone())
                .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], c.filled()));
        }
        legend(&mut chart, SeriesLabelPosition::UpperRight)
    })
}

/// A map of the bound over a horizontal slice.
#[derive(Debug, Clone, PartialEq)]
pub struct BoundMap {
    pub title: String,
    pub room_m: [f64; 3],
    pub z_m: f64,
    pub step_m: f64,
    pub cells: Vec<localize::design::MapCell>,
    pub sensors_m: Vec<[f64; 3]>,
}

/// The colour of a bound between `lo` and `hi` on a log scale: dark blue
/// (low) through green to yellow (high).
fn ramp(v: f64, lo: f64, hi: f64) -> RGBColor {
    let t = if hi > lo {
        ((v.ln() - lo.ln()) / (hi.ln() - lo.ln())).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let stops = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let x = t * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    let mix = |a: f64, b: f64| (a + (b - a) * f).round() as u8;
    RGBColor(
        mix(stops[i].0, stops[i + 1].0),
        mix(stops[i].1, stops[i + 1].1),
        mix(stops[i].2, stops[i + 1].2),
    )
}

/// The bound map, with the sensors within a metre of the slice marked.
pub fn bound_map(map: &BoundMap) -> Result<String, FigureError> {
    svg("bound map", |root| {
        let finite = || {
            map.cells
                .iter()
                .map(|c| c.position_m * 100.0)
                .filter(|v| v.is_finite() && *v > 0.0)
        };
        let lo = finite().fold(f64::INFINITY, f64::min);
        let hi = finite().fold(0.0, f64::max);
        let mut chart = chart_on(
            root,
            format!(
                "{} at z = {:.2} m: {} cm (dark) to {} cm (bright)",
                map.title,
                map.z_m,
                number(lo),
                number(hi)
            ),
            45,
        )
        .build_cartesian_2d(0.0..map.room_m[0], 0.0..map.room_m[1])
        .map_err(e)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(FONT)
            .draw()
            .map_err(e)?;
        let h = map.step_m / 2.0;
        chart
            .draw_series(map.cells.iter().map(|c| {
                let v = c.position_m * 100.0;
                let col = if v.is_finite() {
                    ramp(v, lo, hi)
                } else {
                    RGBColor(255, 255, 255)
                };
                Rectangle::new(
                    [(c.x_m - h, c.y_m - h), (c.x_m + h, c.y_m + h)],
                    col.filled(),
                )
            }))
            .map_err(e)?;
        chart
            .draw_series(
                map.sensors_m
                    .iter()
                    .map(|q| TriangleMarker::new((q[0], q[1]), 7, RED.filled())),
            )
            .map_err(e)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests;
