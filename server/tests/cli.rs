//! The `carpal` command line as a user meets it: the JSON contract and clear errors, `carpal
//! tune` with a small budget and `carpal bench serial` against `carpal devsim` for a second.

use std::process::{Command, Output};

fn carpal(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_carpal"))
        .args(args)
        .output()
        .expect("carpal runs")
}

/// `carpal simulate --group <group> --controller <controller>`, then `extra`.
fn simulate(group: &str, controller: &str, extra: &[&str]) -> Output {
    let mut args = vec!["simulate", "--group", group, "--controller", controller];
    args.extend_from_slice(extra);
    carpal(&args)
}

/// `carpal simulate` with a gains file.
fn simulate_with_gains(group: &str, controller: &str, gains: &str) -> Output {
    simulate(group, controller, &["--gains", gains])
}

/// Exit status 0; on failure the message is the tool's stderr.
fn assert_success(out: &Output) {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A bad invocation: non-zero exit, exactly one line on stderr that says `error:`, no panic,
/// nothing on stdout.
fn assert_clear_error(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "must fail: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "one line: {err:?}");
    assert!(err.starts_with("error:"), "{err:?}");
    assert!(err.contains(needle), "{err:?} should mention {needle:?}");
    assert!(!err.contains("panicked"), "{err:?}");
    assert!(out.stdout.is_empty());
}

fn temp_file(name: &str, text: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("carpal-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn simulate_json_has_the_contract_fields() {
    let out = simulate("1", "pid", &["--duration", "12", "--json"]);
    assert_success(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["controller"], "pid");
    assert_eq!(v["group"], 1);
    assert_eq!(v["duration_s"], 12.0);
    assert_eq!(v["steps"], 12_000);
    for j in ["FE", "AA", "PS"] {
        for f in [
            "e_m_deg",
            "t_s_s",
            "rmse_deg",
            "band_deg",
            "violations",
            "max_abs_u_bar",
        ] {
            assert!(v["joints"][j][f].is_number(), "joints.{j}.{f} in {v}");
        }
    }
    assert!(v["joints"]["FE"]["rmse_deg"].as_f64().unwrap() < 1.0);
}

#[test]
fn simulate_writes_csv_and_svg() {
    let dir = std::env::temp_dir().join(format!("carpal-out-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (csv, svg) = (dir.join("t.csv"), dir.join("f.svg"));
    let (csv_arg, svg_arg) = (csv.to_str().unwrap(), svg.to_str().unwrap());
    let extra = ["--duration", "3", "--csv", csv_arg, "--plot", svg_arg];
    let out = simulate("2", "dlfnn-ntsmc", &extra);
    assert_success(&out);
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("t_s,theta_d_deg_FE,theta_deg_FE,e1_deg_FE,e2_deg_s_FE,u_bar_FE"));
    assert_eq!(header.split(',').count(), 1 + 3 * 6);
    assert_eq!(lines.count(), 3000);
    let svg = std::fs::read_to_string(&svg).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("FE: e1"));
}

#[test]
fn unknown_controller_is_a_clear_error() {
    let out = simulate("1", "lqr", &[]);
    assert_clear_error(&out, "lqr");
}

#[test]
fn negative_duration_is_a_clear_error() {
    let out = simulate("1", "pid", &["--duration", "-5"]);
    assert_clear_error(&out, "duration");
}

#[test]
fn group_out_of_range_is_a_clear_error() {
    let out = simulate("4", "pid", &[]);
    assert_clear_error(&out, "4");
}

#[test]
fn alpha_outside_one_two_is_a_clear_error() {
    // Start from the file `carpal tune` would write, then break α.
    let good = carpal(&["gains", "--preset", "default", "--json"]);
    assert!(good.status.success());
    let start = toml::to_string(&carpal_control::controllers::Gains::default_for(
        carpal_control::controllers::ControllerKind::DlfnnNtsmc,
    ))
    .unwrap();
    let bad = start.replace("alpha = ", "alpha = 2.5 #");
    assert_ne!(bad, start);
    let p = temp_file("alpha.toml", &bad);
    let out = simulate_with_gains("1", "dlfnn-ntsmc", p.to_str().unwrap());
    assert_clear_error(&out, "alpha");
    let out = carpal(&["gains", "--gains", p.to_str().unwrap()]);
    assert_clear_error(&out, "alpha");
}

#[test]
fn a_gains_file_that_does_not_parse_is_a_clear_error() {
    let p = temp_file("broken.toml", "controller = \"pid\"\n[params\nkp = ");
    let out = simulate_with_gains("1", "pid", p.to_str().unwrap());
    assert_clear_error(&out, "does not parse");
    let p = temp_file(
        "unknown.toml",
        "controller = \"pid\"\n[params]\nkp = [1.0, 1.0, 1.0]\nki = [1.0, 1.0, 1.0]\nkd = [0.01, 0.01, 0.01]\ngain = 3\n",
    );
    let out = simulate_with_gains("1", "pid", p.to_str().unwrap());
    assert_clear_error(&out, "does not parse");
    // The one line says where and why, not only that toml failed.
    assert_clear_error(&out, "line 6, column 1: unknown field `gain`");
    let out = simulate_with_gains("1", "pid", "/nonexistent/g.toml");
    assert_clear_error(&out, "cannot read");
}

#[test]
fn gains_file_for_another_controller_is_refused() {
    let text = toml::to_string(&carpal_control::controllers::Gains::default_for(
        carpal_control::controllers::ControllerKind::Pid,
    ))
    .unwrap();
    let p = temp_file("pid.toml", &text);
    let out = simulate_with_gains("1", "do-ismc", p.to_str().unwrap());
    assert_clear_error(&out, "is for pid");
}

#[test]
fn gains_report_for_the_paper_preset() {
    let out = carpal(&["gains", "--preset", "paper", "--json"]);
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for j in ["FE", "AA", "PS"] {
        let r = &v["joints"][j];
        // The paper's gains satisfy eq 35 but not eq 38; T1 runs into thousands of seconds.
        assert!(r["continuity_residual"].as_f64().unwrap().abs() < 1e-6);
        assert!((r["differentiability_residual"].as_f64().unwrap() + 9.48e-4).abs() < 1e-5);
        assert!(r["t1_s"].as_f64().unwrap() > 1000.0);
        assert!(r["t2_s"].as_f64().unwrap() > 1000.0);
    }
    // FE takes the paper's first k1 (2.8e-2), AA the second (1e-2): T1 differs.
    assert!(v["joints"]["FE"]["t1_s"].as_f64() < v["joints"]["AA"]["t1_s"].as_f64());
    assert_eq!(v["joints"]["AA"]["t1_s"], v["joints"]["PS"]["t1_s"]);
    // T1 and T2 are the paper's formulas, not bounds (docs/paper-errata.md, eqs 45/49, 54/57).
    let note = v["note"].as_str().unwrap();
    assert!(
        note.contains("not fixed-time bounds") && note.contains("eqs 54/57"),
        "{note}"
    );
    let text = carpal(&["gains", "--preset", "paper"]);
    assert_success(&text);
    let text = String::from_utf8(text.stdout).unwrap();
    assert!(
        text.contains("(as printed, not bounds*)") && text.contains(note),
        "{text}"
    );
    assert!(
        text.contains("eq 35 residual -2.058e-7 (continuous)"),
        "{text}"
    );
}

#[test]
fn a_printed_plant_file_reproduces_the_preset_exactly() {
    let out = carpal(&["plant", "--preset", "nominal"]);
    assert!(out.status.success());
    let p = temp_file("nominal.toml", &String::from_utf8(out.stdout).unwrap());
    let args = ["--duration", "11", "--json"];
    let from_preset = simulate("2", "do-ismc", &args);
    let from_file = simulate(
        "2",
        "do-ismc",
        &[&args[..], &["--plant-file", p.to_str().unwrap()]].concat(),
    );
    let a: serde_json::Value = serde_json::from_slice(&from_preset.stdout).unwrap();
    let b: serde_json::Value = serde_json::from_slice(&from_file.stdout).unwrap();
    assert_eq!(a["joints"], b["joints"]);
    let bad = temp_file("bad-plant.toml", "dt_s = -1\n");
    let out = simulate("1", "pid", &["--plant-file", bad.to_str().unwrap()]);
    assert_clear_error(&out, "plant file");
}

#[test]
fn patient_json_states_the_true_ranges_by_joint() {
    let out = carpal(&["patient", "--preset", "stroke-spastic", "--json"]);
    assert_success(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    assert_eq!(v["preset"], "stroke-spastic");
    for key in ["passive_range_deg", "active_range_deg"] {
        for j in ["FE", "AA", "PS"] {
            let r = v[key][j]
                .as_array()
                .unwrap_or_else(|| panic!("{key}.{j} in {v}"));
            assert_eq!(r.len(), 2, "{key}.{j}: {r:?}");
            let (lo, hi) = (r[0].as_f64().unwrap(), r[1].as_f64().unwrap());
            assert!(lo < hi, "{key}.{j}: {r:?}");
        }
    }
    // The spastic wrist has lost extension: FE passive max below the healthy 71°.
    assert!(v["passive_range_deg"]["FE"][1].as_f64().unwrap() < 71.0);
    assert!(v["joints"][0]["reflex"]["catch_hold_s"].is_number(), "{v}");
}

#[test]
fn printed_patient_files_are_the_presets_and_load_back() {
    use carpal_control::patient::PatientPreset;
    use carpal_server::experiment::load_patient;
    for preset in PatientPreset::ALL {
        let out = carpal(&["patient", "--preset", preset.name()]);
        assert_success(&out);
        let text = String::from_utf8(out.stdout).unwrap();
        assert!(
            text.starts_with(&format!(
                "# carpal patient --preset {} (docs/patient.md)\n",
                preset.name()
            )),
            "{text}"
        );
        let p = temp_file(&format!("patient-{}.toml", preset.name()), &text);
        assert_eq!(
            load_patient(&p).unwrap(),
            preset.params(),
            "{}",
            preset.name()
        );
    }
    let bad = temp_file(
        "bad-patient.toml",
        &String::from_utf8(carpal(&["patient", "--preset", "healthy"]).stdout)
            .unwrap()
            .replacen(
                "passive_range_deg = [-73.0, 71.0]",
                "passive_range_deg = [71.0, -73.0]",
                1,
            ),
    );
    let e = load_patient(&bad).unwrap_err();
    assert!(
        e.contains("patient file") && e.contains("joints.FE.passive_range_deg min must be < max"),
        "{e}"
    );
    let unknown = temp_file("unknown-patient.toml", "spasticity = 1\n");
    let e = load_patient(&unknown).unwrap_err();
    assert!(
        e.contains("patient file") && e.contains("does not parse"),
        "{e}"
    );
    let out = carpal(&["patient", "--preset", "zombie"]);
    assert!(!out.status.success());
}

#[test]
fn printed_gains_files_are_the_defaults_and_load_back() {
    use carpal_control::controllers::{ControllerKind, Gains};
    for k in ControllerKind::ALL {
        let out = carpal(&["gains", "--toml", "--controller", k.name()]);
        assert!(out.status.success());
        let text = String::from_utf8(out.stdout).unwrap();
        let g: Gains = toml::from_str(&text).unwrap();
        assert_eq!(g, Gains::default_for(k));
        let p = temp_file(&format!("{}.toml", k.name()), &text);
        let run = simulate(
            "1",
            k.name(),
            &["--duration", "2", "--gains", p.to_str().unwrap()],
        );
        assert_success(&run);
    }
}

#[test]
fn bench_rt_reports_the_contract_fields_for_both_loops() {
    let out = carpal(&["bench", "rt", "--seconds", "1", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for r in [&v, &v["tokio_interval"]] {
        for f in ["wake_p50_us", "wake_p99_us", "wake_p999_us", "wake_max_us"] {
            assert!(r[f].as_f64().unwrap() >= 0.0, "{f} in {r}");
        }
        // Every deadline of the second is accounted for: the periods the work ran (counted
        // by the wake-up histogram) and those skipped (counted where they are skipped) add up
        // to the second's 1000, and each overrun skipped at least one (the last may have
        // none left to skip).
        let count = |f: &str| r[f].as_u64().unwrap_or_else(|| panic!("{f} in {r}"));
        assert_eq!(count("periods"), 1000, "{r}");
        assert_eq!(count("served") + count("skipped"), 1000, "{r}");
        assert!(count("overruns") <= count("skipped") + 1, "{r}");
        assert!(r["wake_p50_us"].as_f64() <= r["wake_p99_us"].as_f64());
        assert!(r["wake_p99_us"].as_f64() <= r["wake_max_us"].as_f64().map(|m| m + 1.0));
    }
    // The control loop: a period woken more than 1 ms late has passed its next deadline.
    assert!(v["late_over_1ms"].as_u64() <= v["overruns"].as_u64(), "{v}");
    // The worst window of 1000 holds no more late periods than the loop served.
    for r in [&v, &v["tokio_interval"]] {
        assert!(
            r["late_max_per_window"].as_u64() <= r["served"].as_u64(),
            "{r}"
        );
    }
    assert!(v["realtime"]["sched_fifo"].is_boolean());
    let out = carpal(&["bench", "rt", "--seconds", "0"]);
    assert_clear_error(&out, "0");
}

#[test]
fn serve_refuses_a_lateness_limit_outside_1_to_500() {
    // No limit at all, or one that lets most periods be late, is not a 1 kHz loop. (Were the
    // value taken, the database that cannot be opened would fail it with another message.)
    for bad in ["0", "501", "-1"] {
        let args = [
            "serve",
            "--late-periods-max",
            bad,
            "--db",
            "/nonexistent/c.db",
        ];
        let out = carpal(&args);
        assert_clear_error(&out, bad);
    }
}

#[test]
fn serve_refuses_an_unknown_simulated_patient_and_names_the_presets() {
    let out = carpal(&[
        "serve",
        "--sim-patient",
        "stroke",
        "--db",
        "/nonexistent/c.db",
    ]);
    assert_clear_error(&out, "stroke");
    let err = String::from_utf8_lossy(&out.stderr);
    for name in [
        "none",
        "healthy",
        "stroke-mild",
        "stroke-spastic",
        "parkinsonian",
    ] {
        assert!(err.contains(name), "{err}");
    }
}

/// `carpal tune --controller pid --budget 5`, then `extra`.
fn tune_pid(extra: &[&str]) -> Output {
    carpal(&[&["tune", "--controller", "pid", "--budget", "5"][..], extra].concat())
}

#[test]
fn tune_prints_and_saves_the_gains_and_gives_the_same_file_again() {
    use carpal_control::controllers::{ControllerKind, Gains};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pid.toml");
    let tune = || {
        let run = tune_pid(&["--out", out.to_str().unwrap()]);
        assert_success(&run);
        String::from_utf8(run.stdout).unwrap()
    };
    let printed = tune();
    let mut lines = printed.lines();
    assert_eq!(
        lines.next(),
        Some("# carpal tune --controller pid --budget 5 --plant nominal --seed 1")
    );
    // "# cost C (start S); …": the search keeps the best, so never worse than its start.
    let costs: Vec<f64> = lines.next().unwrap()["# cost ".len()..]
        .split([' ', '(', ')', ';'])
        .filter_map(|w| w.parse().ok())
        .collect();
    assert!(costs.len() == 2 && costs[0] <= costs[1], "{printed}");
    let saved = std::fs::read_to_string(&out).unwrap();
    assert_eq!(saved, printed, "saved as printed");
    let g: Gains = toml::from_str(&printed).unwrap();
    assert_eq!(g.kind(), ControllerKind::Pid);
    assert_ne!(
        g,
        Gains::tuning_start(g.kind()),
        "five evaluations found better"
    );
    // The search is deterministic: the same command writes the same file, bit for bit.
    assert_eq!(tune(), printed);
    // It starts from a gains file for the same controller only.
    let do_ismc = toml::to_string(&Gains::default_for(ControllerKind::DoIsmc)).unwrap();
    let other = temp_file("tune-start.toml", &do_ismc);
    let run = tune_pid(&["--gains", other.to_str().unwrap()]);
    assert_clear_error(&run, "the starting gains are for do-ismc, not pid");
    let run = carpal(&["tune", "--controller", "pid", "--budget", "0"]);
    assert_clear_error(&run, "budget");
}

/// `carpal devsim --pty` (killed when dropped) and the path of its pty. Its stdout stays open
/// (in the child), so that a later line of the emulator's finds a pipe to go to.
struct Devsim(std::process::Child, String);

impl Devsim {
    fn start() -> Devsim {
        use std::io::BufRead;
        let mut child = Command::new(env!("CARGO_BIN_EXE_carpal"))
            .args(["devsim", "--pty"])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("devsim starts");
        let mut first = String::new();
        std::io::BufReader::new(child.stdout.as_mut().unwrap())
            .read_line(&mut first)
            .unwrap();
        let path = first
            .strip_prefix("pty: ")
            .expect(&first)
            .trim()
            .to_string();
        Devsim(child, path)
    }
}

impl Drop for Devsim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn bench_serial_against_the_emulator_reports_its_fields_given_cpu_to_spare() {
    let dev = Devsim::start();
    let args = ["--round-trips", "50", "--seconds", "1"];
    let out = carpal(&[&["bench", "serial", "--port", &dev.1][..], &args].concat());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !err.contains("device timed out"),
        "the link was quiet for 90 ms: like tests/serial this needs a machine with CPU to spare \
         (docs/device-protocol.md, 'What the serial tests need'): {err}"
    );
    assert_success(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k} in {v}"));
    assert_eq!(v["round_trips"], 50, "{v}");
    assert_eq!(v["periods"], 1000, "{v}");
    for q in ["round_trip", "read", "write"] {
        let (p99, max) = (f(&format!("{q}_p99_us")), f(&format!("{q}_max_us")));
        assert!(0.0 < max && p99 <= max + 1.0, "{q} in {v}");
    }
    assert!(f("round_trip_p50_us") <= f("round_trip_p99_us"), "{v}");
    assert!(f("wake_p99_us") >= 0.0, "{v}");
    // The emulator sends a MEASUREMENT every millisecond and a new IMU sample in every
    // other; a new IMU sample comes only with a new frame.
    let (frames, imu) = (f("fresh_frame_share"), f("fresh_imu_share"));
    assert!(0.0 < imu && imu <= frames && frames <= 1.0, "{v}");
    assert!(
        f("slow_io_periods_that_slept") <= f("slow_io_periods"),
        "{v}"
    );
    assert!(f("slow_io_periods") <= 1000.0, "{v}");
    assert!(
        v["counters"].as_array().is_some_and(|c| c.len() == 2),
        "{v}"
    );
    drop(dev);
    let out = carpal(
        &[
            &["bench", "serial", "--port", "/nonexistent/tty"][..],
            &args,
        ]
        .concat(),
    );
    assert_clear_error(&out, "/nonexistent/tty");
}

/// `carpal robustness` on a small study (clinical plant, a spastic patient, 6 members of 12 s)
/// with `extra`.
fn robustness(extra: &[&str]) -> Output {
    let mut args = vec![
        "robustness",
        "--group",
        "2",
        "--plant",
        "clinical",
        "--patient",
        "stroke-spastic",
        "--members",
        "6",
        "--duration",
        "12",
    ];
    args.extend_from_slice(extra);
    carpal(&args)
}

#[test]
fn a_robustness_study_in_shards_merges_into_the_single_runs_result_whatever_the_threads() {
    let whole = robustness(&["--json", "--threads", "1"]);
    assert_success(&whole);
    let two_threads = robustness(&["--json", "--threads", "2"]);
    assert_eq!(whole.stdout, two_threads.stdout);
    let v: serde_json::Value = serde_json::from_slice(&whole.stdout).unwrap();
    assert_eq!(v["controllers"].as_array().unwrap().len(), 4);
    assert_eq!(v["controllers"][0]["controller"], "dlfnn-ntsmc");
    let rmse = &v["controllers"][3]["joints"][0]["rmse_deg"];
    for k in ["median", "p90", "median_lo", "median_hi"] {
        assert!(rmse[k].as_f64().unwrap() > 0.0, "{k}: {rmse}");
    }
    assert!(v["controllers"][1]["dlfnn_ntsmc_win_rate"][0].is_number());
    // Three shards, merged in another order, through their files.
    let dir = temp_file("unused", "").parent().unwrap().to_owned();
    let shards: Vec<String> = (1..=3)
        .map(|k| {
            let path = dir.join(format!("shard{k}.json")).display().to_string();
            let s = format!("{k}/3");
            assert_success(&robustness(&["--shard", &s, "--out", &path]));
            path
        })
        .collect();
    let merged = carpal(&[
        "robustness",
        "merge",
        &shards[2],
        &shards[0],
        &shards[1],
        "--json",
    ]);
    assert_success(&merged);
    assert_eq!(merged.stdout, whole.stdout);
    let svg = dir.join("robustness.svg");
    let plotted = carpal(&[
        "robustness",
        "merge",
        &shards[0],
        &shards[1],
        &shards[2],
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert_success(&plotted);
    assert!(String::from_utf8_lossy(&plotted.stdout).contains("DLFNN wins"));
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // A missing shard, a bad shard and a partial that is not one are refused in one line.
    assert_clear_error(&carpal(&["robustness", "merge", &shards[0]]), "missing");
    assert_clear_error(&robustness(&["--shard", "4/3", "--out", "x.json"]), "K/N");
    let junk = temp_file("junk.json", "{}");
    assert_clear_error(
        &carpal(&["robustness", "merge", junk.to_str().unwrap()]),
        "does not parse",
    );
    assert_clear_error(&robustness(&["--spread", "1.5"]), "spread");
}

#[test]
fn torque_estimate_reports_every_estimator_and_needs_a_patient() {
    let out = carpal(&[
        "torque-estimate",
        "--group",
        "1",
        "--patient",
        "healthy",
        "--duration",
        "20",
        "--json",
    ]);
    assert_success(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let rows = v.as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        let fe = &r["joints"]["FE"];
        assert!(fe["correlation"].as_f64().unwrap() > 0.5, "{r}");
        assert!(fe["true_rms_nm"].as_f64().unwrap() > 0.0);
    }
    assert_clear_error(&carpal(&["torque-estimate", "--group", "1"]), "--patient");
}

#[test]
fn robust_tuning_spends_its_budget_on_the_population() {
    let out_file = temp_file("robust.toml", "");
    let out = carpal(&[
        "tune",
        "--controller",
        "pid",
        "--budget",
        "2",
        "--population",
        "2",
        "--statistic",
        "p90",
        "--plant",
        "clinical",
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert_success(&out);
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(
        text.contains("--population 2 --statistic p90 --spread 0.3"),
        "{text}"
    );
    assert!(String::from_utf8_lossy(&out.stderr).contains("90th-percentile cost over 2 plants"));
    assert_clear_error(
        &carpal(&["tune", "--controller", "pid", "--statistic", "p90"]),
        "--population",
    );
}

// Bad input (issue 12, item 7): each case exits 2 with one line on stderr that names the
// field; none panics, hangs, aborts or runs to a NaN.

/// A bad invocation of issue 12's kind: [`assert_clear_error`] and exit status 2.
fn assert_bad_input(out: &Output, needle: &str) {
    assert_clear_error(out, needle);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// `carpal plant --preset nominal` as a table, to edit as a user would.
fn nominal_plant_table() -> toml::Table {
    let out = carpal(&["plant", "--preset", "nominal"]);
    assert_success(&out);
    String::from_utf8(out.stdout).unwrap().parse().unwrap()
}

/// The nominal plant file with `edit` applied, saved as `name`.
fn edited_plant_file(name: &str, edit: impl FnOnce(&mut toml::Table)) -> std::path::PathBuf {
    let mut t = nominal_plant_table();
    edit(&mut t);
    temp_file(name, &toml::to_string(&t).unwrap())
}

/// The table `key` of the plant file (`joints` is an array: joint `j`).
fn table<'a>(t: &'a mut toml::Table, key: &str, j: usize) -> &'a mut toml::Table {
    match t.get_mut(key).unwrap() {
        toml::Value::Table(inner) => inner,
        toml::Value::Array(a) => a[j].as_table_mut().unwrap(),
        v => panic!("{key} is {v:?}"),
    }
}

/// Set `section.key` (or the top-level `key` when `section` is empty) to `v`.
fn set(t: &mut toml::Table, section: &str, key: &str, v: toml::Value) {
    let target = if section.is_empty() {
        t
    } else {
        table(t, section, 0)
    };
    assert!(target.contains_key(key), "{section}.{key}");
    target.insert(key.to_owned(), v);
}

/// `carpal simulate --group 1 --controller pid --plant-file FILE`, then `extra`.
fn simulate_plant_file(file: &std::path::Path, extra: &[&str]) -> Output {
    let mut args = vec!["--plant-file", file.to_str().unwrap()];
    args.extend_from_slice(extra);
    simulate("1", "pid", &args)
}

#[test]
fn a_nan_valve_limit_is_refused_by_name() {
    // Was: a panic in f64::clamp (plant.rs), exit 101.
    for key in ["p_min_bar", "p_max_bar"] {
        let p = edited_plant_file(&format!("valve-{key}.toml"), |t| {
            set(t, "valve", key, toml::Value::Float(f64::NAN))
        });
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.contains(&format!("{key} = nan")), "{text}");
        let out = simulate_plant_file(&p, &[]);
        assert_bad_input(&out, &format!("valve.{key} must be finite, got NaN"));
        assert_bad_input(&out, "plant file");
    }
}

#[test]
fn a_negative_or_nan_play_half_width_is_refused_by_name() {
    // Was: a panic in the play operator's clamp.
    let widths = |w: [f64; 3]| toml::Value::Array(w.map(toml::Value::Float).to_vec());
    let p = edited_plant_file("play-negative.toml", |t| {
        set(
            t,
            "hysteresis",
            "play_half_width_bar",
            widths([-1.0, 0.3, 0.45]),
        )
    });
    let out = simulate_plant_file(&p, &[]);
    assert_bad_input(
        &out,
        "hysteresis.play_half_width_bar[0] must be >= 0, got -1",
    );
    let p = edited_plant_file("play-nan.toml", |t| {
        set(
            t,
            "hysteresis",
            "play_half_width_bar",
            widths([0.15, f64::NAN, 0.45]),
        )
    });
    let out = simulate_plant_file(&p, &[]);
    assert_bad_input(
        &out,
        "hysteresis.play_half_width_bar[1] must be finite, got NaN",
    );
}

#[test]
fn a_huge_substep_count_is_refused_not_run() {
    // Was: a hang (4 294 967 295 sub-steps per period).
    let p = edited_plant_file("substeps.toml", |t| {
        set(t, "", "substeps", toml::Value::Integer(4_294_967_295))
    });
    let out = simulate_plant_file(&p, &[]);
    assert_bad_input(&out, "substeps must be in 1..=100, got 4294967295");
}

#[test]
fn a_tiny_dt_is_refused_not_allocated() {
    // Was: "memory allocation of 11520000000000 bytes failed" (abort) for 1e-9, and
    // "capacity overflow" (panic) for 1e-15 with --duration 3600.
    for (dt, duration, shown) in [(1e-9, "60", "1e-9"), (1e-15, "3600", "1e-15")] {
        let p = edited_plant_file("dt.toml", |t| set(t, "", "dt_s", toml::Value::Float(dt)));
        let out = simulate_plant_file(&p, &["--duration", duration]);
        assert_bad_input(
            &out,
            &format!("dt_s must be in [0.0001, 0.1] s, got {shown}"),
        );
    }
}

#[test]
fn a_run_of_more_than_3_6_million_periods_is_refused() {
    // dt_s = 0.1 ms is a valid plant, but an hour of it is 36 million periods (6.9 GB of
    // trace): the step count is capped, not only the seconds.
    let p = edited_plant_file("dt-short.toml", |t| {
        set(t, "", "dt_s", toml::Value::Float(1e-4));
    });
    let out = simulate_plant_file(&p, &["--duration", "3600"]);
    assert_bad_input(
        &out,
        "--duration 3600 s at the plant's dt_s = 0.0001 s is 36000000 periods, more than the 3600000",
    );
    // The same plant for 360 s is 3.6 million periods: accepted (the run itself is not
    // started here; a short one is).
    let out = simulate_plant_file(&p, &["--duration", "0.5", "--json"]);
    assert_success(&out);
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["steps"], 5000);
    // Nor a run of no period at all (it reported zeros and exited 0).
    let out = simulate("1", "pid", &["--duration", "0.0004"]);
    assert_bad_input(
        &out,
        "--duration 0.0004 s at the plant's dt_s = 0.001 s is 0 periods: a run needs at least 1",
    );
}

#[test]
fn nan_inf_or_negative_plant_values_are_refused_by_name() {
    // Was: about 60 fields accepted these and the run exited 0 with "e_m inf".
    use toml::Value::Float;
    let cases: &[(&str, &str, f64)] = &[
        ("", "coupling_fe_aa", f64::NAN),
        ("", "coupling_fe_aa", -0.07),
        ("", "coupling_fe_aa", 1.0),
        ("joints", "patient_k_nm_per_rad", f64::INFINITY),
        ("joints", "patient_c_nms_per_rad", -0.02),
        ("joints", "spasticity_c_nms_per_rad", f64::NAN),
        ("joints", "spasticity_threshold_deg_s", -30.0),
        ("joints", "mgl_nm", -0.3),
        ("joints", "mgl_nm", f64::NAN),
        ("joints", "inertia_kg_m2", f64::INFINITY),
        ("joints", "p0_bar", 7.0),
        ("hysteresis", "linear_weight", f64::NAN),
        ("hysteresis", "linear_weight", -0.4),
        ("creep", "amplitude", f64::NAN),
        ("creep", "amplitude", -0.03),
        ("creep", "tau_s", f64::NEG_INFINITY),
        ("imu", "period_s", f64::NAN),
        ("imu", "latency_s", f64::INFINITY),
        ("imu", "angle_noise_deg", -0.03),
        ("imu", "rate_quantum_deg_s", f64::NAN),
        ("muscle", "f0_n", f64::NAN),
        ("muscle", "f0_n", -1.0),
        ("muscle", "k0_n_per_mm", f64::INFINITY),
        ("muscle", "k0_n_per_mm", -1.0),
        ("muscle", "x0_mm", f64::NAN),
        ("muscle", "x0_mm", -8.0),
        ("muscle", "b_relax_factor", -0.55),
        ("valve", "tau_s", f64::NAN),
        ("valve", "delay_s", -0.01),
    ];
    for &(section, key, v) in cases {
        let p = edited_plant_file("field.toml", |t| set(t, section, key, Float(v)));
        let out = simulate_plant_file(&p, &[]);
        let name = match section {
            "" => key.to_owned(),
            "joints" => format!("joints[0].{key}"),
            s => format!("{s}.{key}"),
        };
        assert_bad_input(&out, &format!("plant: {name} must be "));
        if !v.is_finite() {
            assert_bad_input(&out, &format!("{name} must be finite, got {v}"));
        }
    }
    // Play weights that do not sum to 1 (each in [0, 1]).
    let p = edited_plant_file("weights.toml", |t| {
        set(t, "hysteresis", "linear_weight", Float(0.9))
    });
    let out = simulate_plant_file(&p, &[]);
    assert_bad_input(
        &out,
        "hysteresis.linear_weight + hysteresis.play_weights must sum to 1",
    );
}

#[test]
fn a_gains_file_off_eq_35_is_refused_with_the_residual() {
    // Was: α = 1.0000000001 in the default file was accepted and put a 4.58 °/s jump in s at
    // |e1| = l (â, which eq 35 fixes, kept its old value).
    let start = toml::to_string(&carpal_control::controllers::Gains::default_for(
        carpal_control::controllers::ControllerKind::DlfnnNtsmc,
    ))
    .unwrap();
    let bad = start.replace("alpha = ", "alpha = 1.0000000001 #");
    assert_ne!(bad, start);
    let p = temp_file("alpha-eq35.toml", &bad);
    let out = simulate_with_gains("1", "dlfnn-ntsmc", p.to_str().unwrap());
    assert_bad_input(&out, "breaks eq 35");
    assert_bad_input(&out, "residual +4.58");
    assert_bad_input(&out, "surface.a_hat");
    let out = carpal(&["gains", "--gains", p.to_str().unwrap()]);
    assert_bad_input(&out, "residual +4.58");
    // The presets as files load and pass: the paper's (residual −2.058e-7) and the default.
    for preset in ["paper", "default"] {
        let out = carpal(&["gains", "--toml", "--preset", preset]);
        assert_success(&out);
        let p = temp_file(
            &format!("{preset}-dlfnn.toml"),
            &String::from_utf8_lossy(&out.stdout),
        );
        assert_success(&carpal(&["gains", "--gains", p.to_str().unwrap()]));
    }
}

#[test]
fn tune_takes_a_patient_file_and_names_it_in_the_saved_file() {
    let printed = carpal(&["patient", "--preset", "stroke-mild"]);
    assert_success(&printed);
    let patient = temp_file(
        "tune-patient.toml",
        &String::from_utf8_lossy(&printed.stdout),
    );
    let out_file = temp_file("tune-with-patient.toml", "");
    let out = carpal(&[
        "tune",
        "--controller",
        "pid",
        "--budget",
        "1",
        "--patient-file",
        patient.to_str().unwrap(),
        "--out",
        out_file.to_str().unwrap(),
    ]);
    assert_success(&out);
    let text = std::fs::read_to_string(&out_file).unwrap();
    assert!(text.contains("--patient-file "), "{text}");
    let bad = temp_file("bad-patient.toml", "joints = 3\n");
    assert_clear_error(
        &carpal(&[
            "tune",
            "--controller",
            "pid",
            "--patient-file",
            bad.to_str().unwrap(),
        ]),
        "patient file",
    );
}
