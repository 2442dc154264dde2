//! `carpal robustness`: the population study of `carpal_control::population` from the command
//! line, with a progress bar on stderr, shards and their merge, a text table, JSON and box
//! plots (docs/robustness.md).

use crate::experiment::{ControllerArg, ExperimentArgs, gains_for, load_gains};
use crate::report::colour;
use carpal_control::Joint;
use carpal_control::controllers::ControllerKind;
use carpal_control::population::{MemberResult, Partial, Study, StudySpec, merge, statistics};
use clap::{Args, Subcommand};
use plotters::prelude::*;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The largest population one invocation runs (10⁵ plants is hours on two cores: shard it).
pub const MAX_MEMBERS: usize = 1_000_000;

/// `carpal robustness …`.
#[derive(Args, Debug)]
#[command(subcommand_negates_reqs = true, args_conflicts_with_subcommands = true)]
pub struct RobustnessArgs {
    /// `merge`, or nothing to run a study.
    #[command(subcommand)]
    pub command: Option<RobustnessCommand>,
    /// The experiment every member runs (the plant and patient are the presets the members
    /// are sampled around).
    #[command(flatten)]
    pub exp: Option<ExperimentArgs>,
    /// Members of the population (plants × patients).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u64).range(1..=MAX_MEMBERS as u64))]
    pub members: u64,
    /// Relative spread of every parameter around its preset (0.3 = ±30 %).
    #[arg(long, default_value = "0.3", value_parser = parse_spread, allow_negative_numbers = true)]
    pub spread: f64,
    /// The controllers (comma-separated); default every one, the paper's first.
    #[arg(long, value_enum, value_delimiter = ',')]
    pub controllers: Vec<ControllerArg>,
    /// Parameters for one controller (repeatable, one file per controller).
    #[arg(long, value_name = "FILE")]
    pub gains: Vec<PathBuf>,
    /// Worker threads; default every core.
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=1024))]
    pub threads: Option<u64>,
    /// Run only slice K of N (members K−1, K−1+N, …) and write a partial result to --out.
    #[arg(long, value_name = "K/N", value_parser = parse_shard, requires = "out")]
    pub shard: Option<(usize, usize)>,
    /// Where a shard's partial result goes (JSON).
    #[arg(long, value_name = "FILE", requires = "shard")]
    pub out: Option<PathBuf>,
    /// Print the study as JSON instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Draw box plots of RMSE, e_m and saturation per controller and joint as SVG.
    #[arg(long, value_name = "FILE.svg")]
    pub plot: Option<PathBuf>,
}

/// `carpal robustness merge`.
#[derive(Subcommand, Debug)]
pub enum RobustnessCommand {
    /// Combine the partial results of `--shard K/N` runs into the study a single run gives.
    Merge {
        /// The partial results (every shard of one study, any order).
        #[arg(required = true, value_name = "FILE")]
        files: Vec<PathBuf>,
        /// Print the study as JSON instead of the table.
        #[arg(long)]
        json: bool,
        /// Draw box plots as SVG.
        #[arg(long, value_name = "FILE.svg")]
        plot: Option<PathBuf>,
    },
}

fn parse_spread(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("'{s}' is not a number"))?;
    if !(v.is_finite() && (0.0..1.0).contains(&v)) {
        return Err(format!("the spread must be in [0, 1), got {s}"));
    }
    Ok(v)
}

fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let bad = || format!("a shard is K/N with 1 <= K <= N, got '{s}'");
    let (k, n) = s.split_once('/').ok_or_else(bad)?;
    let (k, n): (usize, usize) = (
        k.trim().parse().map_err(|_| bad())?,
        n.trim().parse().map_err(|_| bad())?,
    );
    if k == 0 || k > n {
        return Err(bad());
    }
    Ok((k, n))
}

/// Run the command.
pub fn run(args: RobustnessArgs) -> Result<(), String> {
    if let Some(RobustnessCommand::Merge { files, json, plot }) = args.command {
        let parts = files
            .iter()
            .map(|f| read_partial(f))
            .collect::<Result<Vec<_>, _>>()?;
        let (study, members) = merge(parts)?;
        return output(&study, &members, json, plot.as_deref());
    }
    let exp = args
        .exp
        .as_ref()
        .ok_or("robustness needs --group (or the merge subcommand)")?;
    let files = args
        .gains
        .iter()
        .map(|p| load_gains(p))
        .collect::<Result<Vec<_>, _>>()?;
    let kinds: Vec<ControllerKind> = if args.controllers.is_empty() {
        ControllerKind::ALL.to_vec()
    } else {
        let mut k: Vec<ControllerKind> = args.controllers.iter().map(|&c| c.into()).collect();
        k.dedup();
        k
    };
    let sim = exp.sim_config()?;
    let spec = StudySpec {
        label: format!(
            "{} plant{}, group {}",
            exp.plant_name(),
            exp.patient_name()
                .map_or(String::new(), |p| format!(", patient {p}")),
            exp.group
        ),
        plant: exp.plant_params()?,
        patient: sim.patient,
        trajectory: sim.trajectory.clone(),
        duration_s: sim.duration_s,
        bounds: sim.bounds,
        members: args.members as usize,
        seed: exp.seed,
        spread: args.spread,
        gains: kinds.iter().map(|&k| gains_for(k, &files)).collect(),
    };
    spec.validate()?;
    let (k, n) = args.shard.unwrap_or((1, 1));
    let members = spec.shard_members(k, n);
    let threads = args.threads.map_or_else(
        || std::thread::available_parallelism().map_or(1, |n| n.get()),
        |t| t as usize,
    );
    eprintln!(
        "robustness: {} of {} members ({} ± {:.0} %), {} controllers, {} s each, seed {}, {} threads",
        members.len(),
        spec.members,
        spec.label,
        spec.spread * 100.0,
        spec.gains.len(),
        spec.duration_s,
        spec.seed,
        threads
    );
    let bar = Progress::new(members.len());
    let results = spec.run(&members, threads, &|done, total| bar.show(done, total))?;
    bar.finish();
    if let (Some((k, n)), Some(out)) = (args.shard, &args.out) {
        let partial = Partial {
            spec,
            shard: [k, n],
            members: results,
        };
        let text = serde_json::to_string(&partial)
            .map_err(|e| format!("cannot encode the partial result: {e}"))?;
        std::fs::write(out, text).map_err(|e| format!("cannot write {}: {e}", out.display()))?;
        eprintln!(
            "wrote shard {k}/{n} ({} members) to {}",
            partial.members.len(),
            out.display()
        );
        return Ok(());
    }
    let study = statistics(&spec, &results)?;
    output(&study, &results, args.json, args.plot.as_deref())
}

fn read_partial(path: &Path) -> Result<Partial, String> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| format!("cannot read partial result {}: {e}", path.display()))?;
    serde_json::from_str(&text).map_err(|e| {
        format!(
            "partial result {} does not parse: {e} (is it a --shard --out file?)",
            path.display()
        )
    })
}

fn output(
    study: &Study,
    members: &[MemberResult],
    json: bool,
    plot: Option<&Path>,
) -> Result<(), String> {
    if let Some(path) = plot {
        draw(path, study, members).map_err(|e| format!("cannot draw {}: {e}", path.display()))?;
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(study).map_err(|e| format!("cannot encode JSON: {e}"))?
        );
    } else {
        print!("{}", table(study));
    }
    Ok(())
}

/// The study as a text table, one block per joint (FE and AA; PS is held at 0 by the paper's
/// trajectories and is in the JSON).
pub fn table(study: &Study) -> String {
    let s = &study.spec;
    let mut out = format!(
        "{}: {} members, spread ±{:.0} %, {} s each, seed {}; median [bootstrap 95 % interval] and 90th percentile\n",
        s.label,
        s.members,
        s.spread * 100.0,
        s.duration_s,
        s.seed
    );
    for joint in [Joint::FE, Joint::AA] {
        let j = joint.index();
        out.push_str(&format!(
            "{:<3}{:<13}{:>27}{:>8}{:>9}{:>8}{:>8}{:>8}{:>9}{:>8}{:>7}{:>12}\n",
            joint.name(),
            "",
            "RMSE [deg]",
            "p90",
            "e_m",
            "p90",
            "viol",
            "p90",
            "sat [s]",
            "p90",
            "faults",
            "DLFNN wins"
        ));
        for c in &study.controllers {
            let m = &c.joints[j];
            let title =
                ControllerKind::parse(&c.controller).map_or(c.controller.as_str(), |k| k.title());
            out.push_str(&format!(
                "   {:<13}{:>8.3} [{:.3}, {:.3}]{:>8.3}{:>9.3}{:>8.3}{:>8.1}{:>8.1}{:>9.2}{:>8.2}{:>7}{:>12}\n",
                title,
                m.rmse_deg.median,
                m.rmse_deg.median_lo,
                m.rmse_deg.median_hi,
                m.rmse_deg.p90,
                m.e_m_deg.median,
                m.e_m_deg.p90,
                m.violations.median,
                m.violations.p90,
                m.saturation_s.median,
                m.saturation_s.p90,
                c.faults,
                c.dlfnn_ntsmc_win_rate
                    .map_or("—".to_owned(), |w| format!("{:.0} %", 100.0 * w[j]))
            ));
        }
    }
    out
}

/// A one-line progress bar on stderr: redrawn in place on a terminal, a line per tenth
/// otherwise (a log file or CI).
struct Progress {
    start: Instant,
    tty: bool,
}

impl Progress {
    fn new(total: usize) -> Self {
        let p = Progress {
            start: Instant::now(),
            tty: std::io::stderr().is_terminal(),
        };
        p.show(0, total);
        p
    }

    fn show(&self, done: usize, total: usize) {
        let total = total.max(1);
        let elapsed = self.start.elapsed().as_secs_f64();
        let eta = if done > 0 {
            elapsed / done as f64 * (total - done) as f64
        } else {
            f64::NAN
        };
        let width = 30;
        let filled = done * width / total;
        let line = format!(
            "[{}{}] {done}/{total} members, {elapsed:.0} s elapsed{}",
            "#".repeat(filled),
            "-".repeat(width - filled),
            if eta.is_finite() {
                format!(", about {eta:.0} s left")
            } else {
                String::new()
            }
        );
        if self.tty {
            eprint!("\r{line}  ");
        } else if done == 0 || done == total || (done * 10 / total) != ((done - 1) * 10 / total) {
            eprintln!("{line}");
        }
    }

    fn finish(&self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// Box plots: RMSE, e_m and saturation time per controller, for FE and AA.
fn draw(
    path: &Path,
    study: &Study,
    members: &[MemberResult],
) -> Result<(), Box<dyn std::error::Error>> {
    let root = SVGBackend::new(path, (1200, 1050)).into_drawing_area();
    root.fill(&WHITE)?;
    let s = &study.spec;
    let root = root.titled(
        &format!(
            "{}: {} members, spread ±{:.0} %, {} s, seed {}",
            s.label,
            s.members,
            s.spread * 100.0,
            s.duration_s,
            s.seed
        ),
        ("sans-serif", 22),
    )?;
    let cells = root.split_evenly((3, 2));
    let kinds: Vec<ControllerKind> = s.gains.iter().map(|g| g.kind()).collect();
    type Pick = fn(&carpal_control::population::RunFigures, usize) -> f64;
    let rows: [(&str, Pick); 3] = [
        ("RMSE (deg)", |r, j| r.metrics[j].rmse_deg),
        ("e_m (deg)", |r, j| r.metrics[j].e_m_deg),
        ("time at the input limit (s)", |r, j| r.saturation_s[j]),
    ];
    for (row, (what, pick)) in rows.iter().enumerate() {
        for (col, joint) in [Joint::FE, Joint::AA].into_iter().enumerate() {
            let j = joint.index();
            let columns: Vec<Vec<f64>> = (0..kinds.len())
                .map(|c| {
                    let mut v: Vec<f64> = members
                        .iter()
                        .map(|m| pick(&m.runs[c], j))
                        .filter(|x| x.is_finite())
                        .collect();
                    v.sort_by(f64::total_cmp);
                    v
                })
                .collect();
            let hi = columns
                .iter()
                .flat_map(|c| c.last())
                .fold(0.0f64, |m, &x| m.max(x))
                .max(1e-9)
                * 1.05;
            let n = kinds.len();
            let mut chart = ChartBuilder::on(&cells[row * 2 + col])
                .caption(format!("{}: {what}", joint.name()), ("sans-serif", 16))
                .margin(12)
                .x_label_area_size(28)
                .y_label_area_size(52)
                .build_cartesian_2d(0.0..n as f64, 0.0..hi)?;
            chart
                .configure_mesh()
                .disable_x_mesh()
                .x_labels(n * 2 + 1)
                .x_label_formatter(&|x| {
                    let i = x.floor() as usize;
                    if (x - i as f64 - 0.5).abs() < 0.01 && i < n {
                        kinds[i].title().to_owned()
                    } else {
                        String::new()
                    }
                })
                .draw()?;
            for (i, v) in columns.iter().enumerate() {
                if v.is_empty() {
                    continue;
                }
                let q = |p: f64| {
                    let h = p * (v.len() - 1) as f64;
                    let (a, f) = (h.floor() as usize, h - h.floor());
                    v[a] + f * (v[(a + 1).min(v.len() - 1)] - v[a])
                };
                let (x0, x1, xm) = (i as f64 + 0.25, i as f64 + 0.75, i as f64 + 0.5);
                let col = colour(kinds[i]);
                chart.draw_series([
                    Rectangle::new([(x0, q(0.25)), (x1, q(0.75))], col.mix(0.25).filled()),
                    Rectangle::new([(x0, q(0.25)), (x1, q(0.75))], col.stroke_width(1)),
                ])?;
                chart.draw_series([
                    PathElement::new(vec![(x0, q(0.5)), (x1, q(0.5))], col.stroke_width(3)),
                    PathElement::new(vec![(xm, q(0.75)), (xm, q(0.95))], col.stroke_width(1)),
                    PathElement::new(vec![(xm, q(0.25)), (xm, q(0.05))], col.stroke_width(1)),
                ])?;
                // The members beyond the 5th–95th percentile whiskers, as points.
                chart.draw_series(
                    v.iter()
                        .filter(|&&x| x > q(0.95) || x < q(0.05))
                        .map(|&x| Circle::new((xm, x), 2, col.filled())),
                )?;
            }
        }
    }
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_and_spreads_are_parsed_or_refused_with_the_reason() {
        assert_eq!(parse_shard("2/5"), Ok((2, 5)));
        for bad in ["0/3", "4/3", "3", "a/b", "1/0"] {
            assert!(parse_shard(bad).unwrap_err().contains("K/N"), "{bad}");
        }
        assert_eq!(parse_spread("0.3"), Ok(0.3));
        for bad in ["1", "-0.1", "nan", "x"] {
            assert!(parse_spread(bad).is_err(), "{bad}");
        }
    }
}
