//! The controller lab: `POST /compare` runs `carpal compare` on the simulated robot and never
//! moves the real one.

use crate::app::spawn_app;
use serde_json::{Value, json};
use std::process::Command;

/// `carpal compare --json` for the same experiment, keyed by controller.
fn cli_compare(args: &[&str]) -> Vec<Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_carpal"))
        .arg("compare")
        .args(args)
        .arg("--json")
        .output()
        .expect("carpal compare runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice::<Value>(&out.stdout)
        .expect("JSON")
        .as_array()
        .expect("an array")
        .clone()
}

#[test]
fn a_researcher_compares_controllers_and_gets_what_the_cli_reports() {
    let app = spawn_app();
    let admin = app.admin();
    let res = app.user("rita", "researcher");
    let before = app.get("/device", Some(&admin)).expect(200);

    let r = app
        .post(
            "/compare",
            Some(&res),
            &json!({"group": 2, "duration_s": 4, "columns": 100}),
        )
        .expect(200);
    assert_eq!(
        (r["group"].as_u64(), r["steps"].as_u64()),
        (Some(2), Some(4000)),
        "{r}"
    );
    assert_eq!(r["plant"], "nominal");
    assert_eq!(r["bounds"]["theta_max_deg"]["FE"], 5.0);
    let points = r["t_s"].as_array().unwrap().len();
    assert_eq!(points, 200, "min and max of 100 columns");
    assert_eq!(r["theta_d_deg"]["PS"].as_array().unwrap().len(), points);

    let cli = cli_compare(&["--group", "2", "--duration", "4"]);
    let runs = r["runs"].as_array().unwrap();
    assert_eq!(runs.len(), cli.len());
    for (api, cli) in runs.iter().zip(&cli) {
        assert_eq!(api["controller"], cli["controller"]);
        assert_eq!(api["joints"], cli["joints"], "{}", api["controller"]);
        for j in ["FE", "AA", "PS"] {
            for s in ["theta_deg", "e1_deg", "u_bar"] {
                assert_eq!(
                    api["plot"][j][s].as_array().unwrap().len(),
                    points,
                    "{j} {s}"
                );
            }
        }
    }

    // A subset, in the order asked, with parameters of the researcher's own.
    let mut params = app.get("/controllers", Some(&res)).expect(200)[0]["params"].clone();
    assert_eq!(
        app.get("/controllers", Some(&res)).expect(200)[0]["name"],
        "dlfnn-ntsmc"
    );
    let r2 = app
        .post(
            "/compare",
            Some(&res),
            &json!({"group": 2, "duration_s": 4, "controllers": ["pid", "dlfnn-ntsmc"],
                    "params": {"dlfnn-ntsmc": params.clone()}}),
        )
        .expect(200);
    let names: Vec<_> = r2["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x["controller"].clone())
        .collect();
    assert_eq!(names, [json!("pid"), json!("dlfnn-ntsmc")]);
    assert_eq!(
        r2["runs"][1]["joints"], runs[0]["joints"],
        "the defaults, passed explicitly"
    );
    // α alone moved leaves â off eq 35 (a jump in s at |e1| = l): refused with the residual.
    let mut stale = params.clone();
    stale["surface"]["alpha"] = json!(1.8);
    let d = app
        .post(
            "/compare",
            Some(&res),
            &json!({"group": 2, "duration_s": 4, "controllers": ["dlfnn-ntsmc"],
                    "params": {"dlfnn-ntsmc": stale}}),
        )
        .problem(422);
    assert!(d.contains("breaks eq 35") && d.contains("residual"), "{d}");
    // A change of parameters changes the run: α moved, â re-derived from eq 35.
    let mut surface: carpal_control::ntsmc::SurfaceParams =
        serde_json::from_value(params["surface"].clone()).unwrap();
    surface.alpha = 1.8;
    surface.a_hat = surface.continuous_a_hat();
    params["surface"] = serde_json::to_value(surface).unwrap();
    let r3 = app
        .post(
            "/compare",
            Some(&res),
            &json!({"group": 2, "duration_s": 4, "controllers": ["dlfnn-ntsmc"],
                    "params": {"dlfnn-ntsmc": params}}),
        )
        .expect(200);
    assert_ne!(r3["runs"][0]["joints"], runs[0]["joints"]);

    // The robot did not move and no session was made.
    let after = app.get("/device", Some(&admin)).expect(200);
    assert_eq!(after["state"], before["state"]);
    assert_eq!(after["posture"], before["posture"]);
    assert_eq!(app.get("/sessions", Some(&admin)).expect(200)["total"], 0);
}

#[test]
fn the_lab_refuses_roles_and_input_it_cannot_serve() {
    let app = spawn_app();
    let body = json!({"group": 1, "duration_s": 2});
    assert_eq!(app.post("/compare", None, &body).status, 401);
    for role in ["therapist", "scheduler"] {
        let t = app.user(&format!("u-{role}"), role);
        let d = app.post("/compare", Some(&t), &body).problem(403);
        assert!(d.contains(role), "{d}");
    }
    let admin = app.admin();
    app.post("/compare", Some(&admin), &body).expect(200);
    for (bad, needle) in [
        (json!({"group": 0}), "group"),
        (json!({"group": 1, "duration_s": -3}), "duration_s"),
        (json!({"group": 1, "plant": "stiff"}), "plant"),
        (
            json!({"group": 1, "controllers": ["lqr"]}),
            "unknown controller",
        ),
        (
            json!({"group": 1, "bounds": {"target": "error", "theta_max_deg": {"FE": 0, "AA": 5, "PS": 5},
                "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}}),
            "theta_max_deg.FE",
        ),
        (json!({"group": 1, "speed": 2}), "unknown field"),
    ] {
        let d = app.post("/compare", Some(&admin), &bad).problem(422);
        assert!(d.contains(needle), "{bad}: {d}");
    }
}
