//! What an offline run writes: the full-rate trace as CSV, the paper's figure pair as SVG and
//! the metrics as a table shaped like the paper's Tables I–III.

use crate::experiment::{Run, Scored};
use carpal_control::Joint;
use carpal_control::controllers::ControllerKind;
use carpal_control::sim::{SimConfig, Trace};
use plotters::prelude::*;
use std::fmt::Write as _;
use std::io::Write;
use std::path::Path;

/// Write the full-rate trace: t and, per joint, θd, θ, e1, e2, u, D̂ (units in the header).
pub fn write_csv(path: &Path, trace: &Trace) -> Result<(), String> {
    let err = |e: std::io::Error| format!("cannot write {}: {e}", path.display());
    let f = std::fs::File::create(path).map_err(err)?;
    let mut w = std::io::BufWriter::new(f);
    let mut header = String::from("t_s");
    for j in Joint::ALL {
        let n = j.name();
        write!(
            header,
            ",theta_d_deg_{n},theta_deg_{n},e1_deg_{n},e2_deg_s_{n},u_bar_{n},d_hat_deg_s2_{n}"
        )
        .expect("writing to a String");
    }
    writeln!(w, "{header}").map_err(err)?;
    let mut line = String::new();
    for k in 0..trace.len() {
        line.clear();
        write!(line, "{:.3}", k as f64 * trace.dt_s).expect("String");
        for s in trace.joints() {
            write!(
                line,
                ",{:.4},{:.4},{:.4},{:.4},{:.5},{:.3}",
                s.theta_d_deg[k],
                s.theta_deg[k],
                s.e1_deg[k],
                s.e2_deg_s[k],
                s.u_bar[k],
                s.d_hat_deg_s2[k]
            )
            .expect("String");
        }
        writeln!(w, "{line}").map_err(err)?;
    }
    w.flush().map_err(err)
}

/// Colours per controller, the paper's where it has them (blue, green, orange).
/// The colour of a controller in every figure.
pub fn colour(kind: ControllerKind) -> RGBColor {
    match kind {
        ControllerKind::DlfnnNtsmc => RGBColor(31, 90, 200),
        ControllerKind::RbfnnSmc => RGBColor(30, 150, 60),
        ControllerKind::DoIsmc => RGBColor(230, 130, 20),
        ControllerKind::Pid => RGBColor(140, 60, 160),
    }
}

/// At most this many points per plotted series (the record keeps every sample).
const PLOT_POINTS: usize = 1500;

fn decimated(v: &[f64], dt: f64) -> impl Iterator<Item = (f64, f64)> + '_ {
    let step = v.len().div_ceil(PLOT_POINTS).max(1);
    v.iter()
        .enumerate()
        .step_by(step)
        .map(move |(k, &x)| (k as f64 * dt, x))
}

fn range(vs: &[&[f64]], pad: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vs {
        for &x in v.iter().filter(|x| x.is_finite()) {
            lo = lo.min(x);
            hi = hi.max(x);
        }
    }
    if !(lo.is_finite() && hi.is_finite()) {
        return (-1.0, 1.0);
    }
    let m = ((hi - lo) * pad).max(1e-3);
    (lo - m, hi + m)
}

/// The paper's figure pair for FE and AA: tracking (θd and θ), tracking errors with the bounds,
/// and the control input, one column per joint.
pub fn write_svg(path: &Path, title: &str, sim: &SimConfig, runs: &[&Run]) -> Result<(), String> {
    draw_svg(path, title, sim, runs).map_err(|e| format!("cannot draw {}: {e}", path.display()))
}

fn draw_svg(
    path: &Path,
    title: &str,
    sim: &SimConfig,
    runs: &[&Run],
) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(path, (1200, 1000)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(title, ("sans-serif", 22))?;
    let cells = root.split_evenly((3, 2));
    let dt = sim.plant.dt_s;
    let t_end = sim.duration_s;
    for (col, joint) in [Joint::FE, Joint::AA].into_iter().enumerate() {
        let j = joint.index();
        let name = joint.name();
        // Row 1: tracking.
        let theta_d = runs[0].trace.joint(j).theta_d_deg;
        let mut series: Vec<&[f64]> = vec![theta_d];
        series.extend(runs.iter().map(|r| r.trace.joint(j).theta_deg));
        let (lo, hi) = range(&series, 0.05);
        let mut c = ChartBuilder::on(&cells[col])
            .caption(format!("{name}: θd and θ (deg)"), ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(28)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..t_end, lo..hi)?;
        c.configure_mesh().x_desc("t (s)").y_desc("deg").draw()?;
        c.draw_series(LineSeries::new(decimated(theta_d, dt), RED.stroke_width(2)))?
            .label("θd")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], RED));
        // The first run (the paper's controller) is drawn last, on top.
        for r in runs.iter().rev() {
            let col = colour(r.kind);
            c.draw_series(LineSeries::new(
                decimated(r.trace.joint(j).theta_deg, dt),
                col.stroke_width(1),
            ))?
            .label(r.kind.title())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], col));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()?;
        // Row 2: errors and the bound (when the bounds are on the errors).
        let bound = sim.bounds.theta_max_deg[j];
        let errs: Vec<&[f64]> = runs.iter().map(|r| r.trace.joint(j).e1_deg).collect();
        // Zoom on the errors; draw the bounds when they fall inside the view.
        let (elo, ehi) = range(&errs, 0.05);
        let half = elo.abs().max(ehi.abs());
        let (elo, ehi) = (-half, half);
        let on_errors = sim.bounds.target == carpal_control::BoundTarget::Error;
        let bound_note = if on_errors && bound > half {
            format!(" — bounds ±{bound}° outside the view")
        } else if on_errors {
            format!(" — bounds ±{bound}°")
        } else {
            String::new()
        };
        let mut c = ChartBuilder::on(&cells[2 + col])
            .caption(
                format!("{name}: e1 = θ − θd (deg){bound_note}"),
                ("sans-serif", 16),
            )
            .margin(12)
            .x_label_area_size(28)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..t_end, elo..ehi)?;
        c.configure_mesh().x_desc("t (s)").y_desc("deg").draw()?;
        for r in runs.iter().rev() {
            c.draw_series(LineSeries::new(
                decimated(r.trace.joint(j).e1_deg, dt),
                colour(r.kind).stroke_width(1),
            ))?;
        }
        if on_errors && bound <= half {
            for b in [bound, -bound] {
                c.draw_series(LineSeries::new(
                    [(0.0, b), (t_end, b)],
                    BLACK.stroke_width(1),
                ))?;
            }
        }
        // Row 3: control input.
        let us: Vec<&[f64]> = runs.iter().map(|r| r.trace.joint(j).u_bar).collect();
        let (ulo, uhi) = range(&us, 0.05);
        let mut c = ChartBuilder::on(&cells[4 + col])
            .caption(format!("{name}: u = ΔP (bar)"), ("sans-serif", 16))
            .margin(12)
            .x_label_area_size(28)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..t_end, ulo..uhi)?;
        c.configure_mesh().x_desc("t (s)").y_desc("bar").draw()?;
        for r in runs.iter().rev() {
            c.draw_series(LineSeries::new(
                decimated(r.trace.joint(j).u_bar, dt),
                colour(r.kind).stroke_width(1),
            ))?;
        }
    }
    root.present()?;
    Ok(())
}

/// The paper's hardware figures (Tables I–III): e_m FE, e_m AA, t_s FE, t_s AA, RMSE FE,
/// RMSE AA, band FE, band AA.
pub fn paper_row(group: u8, kind: ControllerKind) -> Option<[f64; 8]> {
    let rows: [[[f64; 8]; 3]; 3] = [
        [
            [2.7, 1.7, 1.9, 2.3, 0.2, 0.2, 0.5, 0.8],
            [4.0, 4.9, 4.7, 3.4, 0.6, 0.7, 1.2, 1.6],
            [6.3, 11.7, 4.4, 4.6, 0.5, 0.4, 1.0, 1.1],
        ],
        [
            [2.6, 0.9, 2.1, 1.7, 0.2, 0.2, 0.4, 0.7],
            [3.8, 5.4, 4.6, 3.4, 0.6, 0.7, 1.3, 1.6],
            [4.0, 5.9, 4.3, 5.0, 0.6, 0.5, 0.8, 0.7],
        ],
        [
            [2.4, 0.7, 1.8, 1.7, 0.3, 0.3, 0.5, 0.7],
            [6.4, 6.9, 2.3, 2.3, 0.5, 0.6, 1.0, 1.3],
            [6.0, 10.0, 4.6, 4.7, 0.7, 0.6, 1.3, 1.3],
        ],
    ];
    let g = rows.get(usize::from(group).checked_sub(1)?)?;
    match kind {
        ControllerKind::DlfnnNtsmc => Some(g[0]),
        ControllerKind::RbfnnSmc => Some(g[1]),
        ControllerKind::DoIsmc => Some(g[2]),
        ControllerKind::Pid => None,
    }
}

/// The comparison table, shaped like the paper's Tables I–III, with the paper's figures
/// beneath and our extra columns (violations, max |u|) beside.
pub fn table(group: u8, runs: &[Scored]) -> String {
    let mut out = String::new();
    let head = format!(
        "{:<16}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7} |{:>6}{:>6}{:>8}{:>8}\n",
        "",
        "e_m1",
        "e_m2",
        "t_s1",
        "t_s2",
        "RMSE1",
        "RMSE2",
        "band1",
        "band2",
        "viol1",
        "viol2",
        "|u|max1",
        "|u|max2"
    );
    out.push_str(&head);
    out.push_str(&format!(
        "{:<16}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7}{:>7} |{:>6}{:>6}{:>8}{:>8}\n",
        "",
        "[deg]",
        "[deg]",
        "[s]",
        "[s]",
        "[deg]",
        "[deg]",
        "[deg]",
        "[deg]",
        "",
        "",
        "[bar]",
        "[bar]"
    ));
    for r in runs {
        let (fe, aa) = (&r.metrics[0], &r.metrics[1]);
        out.push_str(&format!(
            "{:<16}{:>7.2}{:>7.2}{:>7.2}{:>7.2}{:>7.3}{:>7.3}{:>7.2}{:>7.2} |{:>6}{:>6}{:>8.2}{:>8.2}\n",
            r.kind.title(),
            fe.e_m_deg,
            aa.e_m_deg,
            fe.t_s_s,
            aa.t_s_s,
            fe.rmse_deg,
            aa.rmse_deg,
            fe.band_deg,
            aa.band_deg,
            fe.violations,
            aa.violations,
            fe.max_abs_u_bar,
            aa.max_abs_u_bar
        ));
    }
    out.push_str("paper (hardware):\n");
    for r in runs {
        if let Some(p) = paper_row(group, r.kind) {
            out.push_str(&format!(
                "{:<16}{:>7.1}{:>7.1}{:>7.1}{:>7.1}{:>7.1}{:>7.1}{:>7.1}{:>7.1}\n",
                r.kind.title(),
                p[0],
                p[1],
                p[2],
                p[3],
                p[4],
                p[5],
                p[6],
                p[7]
            ));
        }
    }
    out
}
