//! The OpenAPI document completed with what utoipa's derives cannot say (issue 11, defect 9):
//! `trajectory` as a catalogue name *or* a trajectory object, the numeric ranges the
//! validation enforces on joint bounds, the answers every extractor can give (400, 401, 413,
//! 415, 422) as problem documents, and unique operation ids. docs/api.md, "The contract".
//!
//! The document is the contract schemathesis tests (tests/schemathesis/run.sh): every schema
//! here must accept what the server accepts and refuse nothing it accepts.

use crate::model::{HARDWARE_THETA_MAX_DEG, HARDWARE_THETA_V_MAX_DEG_S};
use crate::session::plan::CATALOGUE;
use serde_json::{Map, Value, json};

/// `#/components/schemas/NAME`.
fn component(name: &str) -> Value {
    json!({ "$ref": format!("#/components/schemas/{name}") })
}

/// Three numbers in joint order FE, AA, PS (deg), as trajectory objects carry postures.
fn posture(description: &str) -> Value {
    json!({"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
           "description": description})
}

/// The trajectory objects of `carpal_control::trajectory::Trajectory` (`kind`-tagged; no other
/// field than the kind's own is accepted).
fn trajectory_object() -> Value {
    let kind = |k: &str| json!({"type": "string", "enum": [k]});
    let object = |k: &str, description: &str, fields: Value, required: &[&str]| {
        let mut props = Map::new();
        props.insert("kind".into(), kind(k));
        if let Value::Object(f) = fields {
            props.extend(f);
        }
        let mut req = vec!["kind"];
        req.extend_from_slice(required);
        json!({"type": "object", "title": k, "description": description, "properties": props,
               "required": req, "additionalProperties": false})
    };
    json!({
        "description": "A trajectory object, tagged by `kind`; GET /trajectories shows the \
            catalogue's as `definition`.",
        "oneOf": [
            object("group1", "The paper's Group 1.", json!({}), &[]),
            object("group2", "The paper's Group 2 (decaying amplitude).", json!({}), &[]),
            object("group3", "The paper's Group 3 (rising frequency).", json!({}), &[]),
            object("hold", "A constant posture.",
                json!({"theta_deg": posture("The posture (deg), FE, AA, PS.")}), &["theta_deg"]),
            object("sine-sweep", "A linear chirp per joint, faded in and out.",
                json!({"amplitude_deg": posture("Amplitude per joint (deg), FE, AA, PS."),
                       "f0_hz": {"type": "number", "minimum": 0, "description": "Start frequency (Hz)."},
                       "f1_hz": {"type": "number", "minimum": 0, "description": "End frequency (Hz)."},
                       "duration_s": {"type": "number", "exclusiveMinimum": 0,
                                      "description": "Length of the sweep (s)."}}),
                &["amplitude_deg", "f0_hz", "f1_hz", "duration_s"]),
            object("min-jerk", "Minimum-jerk moves between waypoints (times strictly increasing).",
                json!({"waypoints": {"type": "array", "minItems": 1, "items": {
                    "type": "object", "additionalProperties": false,
                    "required": ["t_s", "theta_deg"],
                    "properties": {"t_s": {"type": "number", "description": "When it is reached (s)."},
                                   "theta_deg": posture("The posture (deg), FE, AA, PS.")}}}}),
                &["waypoints"]),
        ]
    })
}

/// The schemas this module adds to the components.
fn schemas() -> Vec<(&'static str, Value)> {
    let names: Vec<&str> = CATALOGUE.iter().map(|n| n.name).collect();
    let per_joint = |description: &str, max: [f64; 3], unit: &str| {
        let joint = |i: usize, name: &str| {
            json!({"type": "number", "format": "double", "exclusiveMinimum": 0, "maximum": max[i],
                   "description": format!("{name} ({unit}), > 0 and at most {} {unit}", max[i])})
        };
        json!({"type": "object", "description": description, "additionalProperties": false,
               "required": ["FE", "AA", "PS"],
               "properties": {"FE": joint(0, "Flexion/extension"),
                              "AA": joint(1, "Abduction/adduction"),
                              "PS": joint(2, "Pronation/supination")}})
    };
    let interval = |i: usize, description: &str| {
        let hw = HARDWARE_THETA_MAX_DEG[i];
        json!({"type": "array", "minItems": 2, "maxItems": 2,
               "items": {"type": "number", "format": "double", "minimum": -hw, "maximum": hw},
               "description": format!("{description} (deg), within [-{hw}, {hw}]")})
    };
    vec![
        (
            "TrajectoryName",
            json!({"type": "string", "enum": names,
                   "description": "A catalogue trajectory (GET /trajectories)."}),
        ),
        ("TrajectoryObject", trajectory_object()),
        (
            "Trajectory",
            json!({"description": "A catalogue name or a trajectory object.",
                   "oneOf": [component("TrajectoryName"), component("TrajectoryObject")]}),
        ),
        (
            "JointThetaMaxDeg",
            per_joint(
                "θ̄ per joint (deg), within the hardware's range.",
                HARDWARE_THETA_MAX_DEG,
                "deg",
            ),
        ),
        (
            "PerJointRange",
            json!({"type": "object", "additionalProperties": false,
                   "description": "[min, max] per joint (deg), min < max, within the hardware's \
                       range. Angles are anatomical: min is flexion, radial deviation or \
                       pronation, max extension, ulnar deviation or supination.",
                   "required": ["FE", "AA", "PS"],
                   "properties": {"FE": interval(0, "Flexion (min) to extension (max)"),
                                  "AA": interval(1, "Radial (min) to ulnar (max) deviation"),
                                  "PS": interval(2, "Pronation (min) to supination (max)")}}),
        ),
        (
            "SafeRangeInput",
            json!({"description": "A safe range: `range_deg`, or `theta_max_deg` as shorthand \
                       for [-θ̄, θ̄], with `theta_v_max_deg_s`.",
                   "oneOf": [
                       {"type": "object", "title": "range", "additionalProperties": false,
                        "required": ["range_deg", "theta_v_max_deg_s"],
                        "properties": {"range_deg": component("PerJointRange"),
                                       "theta_v_max_deg_s": component("JointSpeedDegS")}},
                       {"type": "object", "title": "symmetric", "additionalProperties": false,
                        "required": ["theta_max_deg", "theta_v_max_deg_s"],
                        "properties": {"theta_max_deg": component("JointThetaMaxDeg"),
                                       "theta_v_max_deg_s": component("JointSpeedDegS")}}]}),
        ),
        (
            "JointSpeedDegS",
            per_joint(
                "θ̄v per joint (deg/s), within the hardware's limit.",
                [HARDWARE_THETA_V_MAX_DEG_S; 3],
                "deg/s",
            ),
        ),
    ]
}

/// Wherever a schema (a component, or one utoipa inlined, as in `Page_Session`) has a property
/// `trajectory` declared as a bare object, or `theta_max_deg` / `theta_v_max_deg_s` as the
/// range-less `PerJointF64`, point it at this module's schema, keeping its description.
/// Returns how many were changed.
fn retarget(v: &mut Value) -> usize {
    let mut n = 0;
    match v {
        Value::Object(m) => {
            if let Some(Value::Object(props)) = m.get_mut("properties") {
                for (name, p) in props.iter_mut() {
                    // An optional one (`oneOf: [null, $ref]`): retarget the reference inside.
                    let p = match p.get_mut("oneOf").and_then(Value::as_array_mut) {
                        Some(alts) => match alts
                            .iter_mut()
                            .find(|a| a.get("type") != Some(&json!("null")))
                        {
                            Some(r) => r,
                            None => continue,
                        },
                        None => p,
                    };
                    let untyped = p.get("properties").is_none();
                    // `Option<Object>`: `type: [object, null]`, made `oneOf: [null, $ref]`.
                    let nullable = p.get("type") == Some(&json!(["object", "null"])) && untyped;
                    let bare_object = p.get("type") == Some(&json!("object")) && untyped;
                    let per_joint =
                        p.get("$ref") == Some(&json!("#/components/schemas/PerJointF64"));
                    let target = match name.as_str() {
                        "trajectory" if bare_object || nullable => "Trajectory",
                        "theta_max_deg" if per_joint => "JointThetaMaxDeg",
                        "theta_v_max_deg_s" if per_joint => "JointSpeedDegS",
                        _ => continue,
                    };
                    let mut r = component(target);
                    // A description beside a $ref is allowed in OpenAPI 3.1.
                    if let Some(d) = p.get("description") {
                        r["description"] = d.clone();
                    }
                    if nullable {
                        r = json!({"oneOf": [{"type": "null"}, r]});
                    }
                    *p = r;
                    n += 1;
                }
            }
            for x in m.values_mut() {
                n += retarget(x);
            }
        }
        Value::Array(a) => {
            for x in a {
                n += retarget(x);
            }
        }
        _ => {}
    }
    n
}

/// OpenAPI links from what creates a resource to what uses its id, so schemathesis's stateful
/// phase (and a generated client) can follow them: (path, method, status, operation ids).
const LINKS: &[(&str, &str, &str, &[&str])] = &[
    (
        "/patients",
        "post",
        "201",
        &[
            "patients_get",
            "patients_patch",
            "patients_delete",
            "patients_history",
        ],
    ),
    (
        "/sessions",
        "post",
        "201",
        &[
            "sessions_get",
            "sessions_patch",
            "sessions_cancel",
            "sessions_start",
            "sessions_stop",
            "sessions_samples_csv",
            "sessions_samples_parquet",
        ],
    ),
    (
        "/patients/{id}/assessments",
        "post",
        "201",
        &["assessments_get", "assessments_stop", "assessments_accept"],
    ),
    (
        "/users",
        "post",
        "201",
        &["auth_change_user", "auth_remove_user"],
    ),
];

fn add_links(v: &mut Value) {
    for (path, method, status, targets) in LINKS {
        let pointer = format!(
            "/paths/{}/{method}/responses/{status}",
            path.replace('~', "~0").replace('/', "~1")
        );
        let Some(r) = v.pointer_mut(&pointer) else {
            panic!("the OpenAPI document has no {pointer}");
        };
        let links: Map<String, Value> = targets
            .iter()
            .map(|id| {
                let link = json!({"operationId": id,
                                  "parameters": {"id": "$response.body#/id"}});
                ((*id).to_owned(), link)
            })
            .collect();
        r["links"] = Value::Object(links);
    }
}

/// A problem-document response.
fn problem(description: &str) -> Value {
    json!({"description": description, "content": {"application/problem+json": {
        "schema": component("Problem")}}})
}

/// What each generic answer means.
fn generic(status: &str) -> &'static str {
    match status {
        "400" => "Malformed: the body is not JSON, or a path or query parameter does not parse",
        "401" => "Not signed in: no, unknown or expired token",
        "403" => "The role may not do this",
        "404" => "Not found",
        "409" => "Not possible in this state",
        "413" => "The body is over 64 KiB",
        "415" => "The body is not application/json",
        "422" => "Well-formed but invalid: unknown fields, wrong types, values out of range",
        "429" => "Too many attempts",
        "503" => "Unavailable",
        _ => "Error",
    }
}

/// Complete the document generated from the handlers (see the module's doc).
pub fn complete(doc: utoipa::openapi::OpenApi) -> Value {
    let mut v = serde_json::to_value(doc).expect("the OpenAPI document serialises");
    retarget(&mut v);
    let schemas = v
        .pointer_mut("/components/schemas")
        .and_then(Value::as_object_mut)
        .expect("the document has schemas");
    for (name, s) in self::schemas() {
        schemas.insert(name.into(), s);
    }
    let paths = v
        .get_mut("paths")
        .and_then(Value::as_object_mut)
        .expect("the document has paths");
    for ops in paths.values_mut() {
        let Some(ops) = ops.as_object_mut() else {
            continue;
        };
        for op in ops.values_mut() {
            complete_operation(op);
        }
    }
    add_links(&mut v);
    v
}

fn complete_operation(op: &mut Value) {
    // Unique ids: handlers of different modules share names (`create`, `list`, `get`).
    let id = match (
        op.pointer("/tags/0").and_then(Value::as_str),
        op.get("operationId").and_then(Value::as_str),
    ) {
        (Some(tag), Some(id)) => Some(format!("{tag}_{id}")),
        _ => None,
    };
    if let Some(id) = id {
        op["operationId"] = id.into();
    }
    let public = op
        .get("security")
        .and_then(Value::as_array)
        .is_some_and(|s| s.iter().all(|r| r.as_object().is_some_and(Map::is_empty)));
    let has_params = op
        .get("parameters")
        .and_then(Value::as_array)
        .is_some_and(|p| !p.is_empty());
    let has_body = op.get("requestBody").is_some();
    let responses = op
        .get_mut("responses")
        .and_then(Value::as_object_mut)
        .expect("every operation has responses");
    // What the extractors answer: Id and ApiQuery 400, CurrentUser 401, ApiJson 400, 413,
    // 415 and 422 (error.rs).
    let mut add: Vec<&str> = Vec::new();
    if has_params || has_body {
        add.push("400");
    }
    if !public {
        add.push("401");
    }
    if has_body {
        add.extend(["413", "415", "422"]);
    }
    for status in add {
        responses
            .entry(status)
            .or_insert_with(|| problem(generic(status)));
    }
    // Every error is a problem document (error.rs), whatever utoipa guessed.
    for (status, r) in responses.iter_mut() {
        if status.starts_with('4') || status.starts_with('5') {
            let description = r
                .get("description")
                .and_then(Value::as_str)
                .filter(|d| !d.is_empty())
                .map(str::to_owned)
                .unwrap_or_else(|| generic(status).to_owned());
            *r = problem(&description);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn doc() -> Value {
        super::super::api().1
    }

    fn resolve<'a>(doc: &'a Value, s: &'a Value) -> &'a Value {
        match s.get("$ref").and_then(Value::as_str) {
            Some(r) => doc
                .pointer(r.trim_start_matches('#'))
                .unwrap_or_else(|| panic!("{r} resolves")),
            None => s,
        }
    }

    /// Every property named `name` anywhere in `v`.
    fn properties<'a>(v: &'a Value, name: &str, out: &mut Vec<&'a Value>) {
        match v {
            Value::Object(m) => {
                if let Some(p) = m.get("properties").and_then(|p| p.get(name)) {
                    out.push(p);
                }
                m.values().for_each(|x| properties(x, name, out));
            }
            Value::Array(a) => a.iter().for_each(|x| properties(x, name, out)),
            _ => {}
        }
    }

    /// Issue 11, defect 9: `trajectory` was `type: object`, so a catalogue name, which the
    /// server takes and returns, broke the contract.
    #[test]
    fn trajectory_is_a_catalogue_name_or_an_object() {
        let d = doc();
        // Everywhere, inlined copies too (utoipa inlines `Session` into `Page_Session`).
        for (name, target, at_least) in [
            ("trajectory", "Trajectory", 3),
            ("theta_max_deg", "JointThetaMaxDeg", 2),
            ("theta_v_max_deg_s", "JointSpeedDegS", 2),
        ] {
            let mut found = Vec::new();
            properties(&d, name, &mut found);
            assert!(found.len() >= at_least, "{name}: {found:?}");
            for p in found {
                // An optional one is `oneOf: [null, $ref]`.
                let p = p["oneOf"]
                    .as_array()
                    .and_then(|a| a.iter().find(|x| x.get("$ref").is_some()))
                    .unwrap_or(p);
                assert_eq!(
                    p["$ref"],
                    format!("#/components/schemas/{target}"),
                    "{name}: {p}"
                );
            }
        }
        for schema in ["NewSession", "Session"] {
            let t = &d["components"]["schemas"][schema]["properties"]["trajectory"];
            // A session record's is optional (null for an assessment): `oneOf: [null, $ref]`.
            let t = t["oneOf"]
                .as_array()
                .and_then(|a| a.iter().find(|x| x.get("$ref").is_some()))
                .unwrap_or(t);
            let t = resolve(&d, t);
            let alts = t["oneOf"]
                .as_array()
                .unwrap_or_else(|| panic!("{schema}: {t}"));
            let name = resolve(&d, &alts[0]);
            assert_eq!(name["type"], "string", "{schema}");
            let names: Vec<&str> = CATALOGUE.iter().map(|n| n.name).collect();
            assert_eq!(name["enum"], json!(names));
            let objects = resolve(&d, &alts[1])["oneOf"].as_array().unwrap().clone();
            let kinds: Vec<&Value> = objects
                .iter()
                .map(|o| &o["properties"]["kind"]["enum"][0])
                .collect();
            for k in ["group1", "hold", "sine-sweep", "min-jerk"] {
                assert!(kinds.contains(&&json!(k)), "{schema}: {kinds:?}");
            }
        }
    }

    /// Every catalogue trajectory's definition and every kind's example fits the object schema
    /// by its fields: the schema names exactly what the parser takes.
    #[test]
    fn the_trajectory_object_schema_names_the_parsers_fields() {
        let objects = trajectory_object()["oneOf"].as_array().unwrap().clone();
        for n in CATALOGUE {
            let def = serde_json::to_value((n.trajectory)()).unwrap();
            let kind = def["kind"].clone();
            let o = objects
                .iter()
                .find(|o| o["properties"]["kind"]["enum"][0] == kind)
                .unwrap_or_else(|| panic!("no schema for {kind}"));
            let fields: Vec<&String> = def.as_object().unwrap().keys().collect();
            let props: Vec<&String> = o["properties"].as_object().unwrap().keys().collect();
            let mut a = fields.clone();
            let mut b = props.clone();
            a.sort();
            b.sort();
            assert_eq!(a, b, "{kind}");
            assert!(crate::session::plan::trajectory(&def).is_ok());
        }
    }

    #[test]
    fn joint_bounds_declare_the_ranges_the_validation_enforces() {
        let d = doc();
        let deg = resolve(
            &d,
            &d["components"]["schemas"]["SessionBounds"]["properties"]["theta_max_deg"],
        );
        assert_eq!(deg["properties"]["FE"]["maximum"], 60.0);
        assert_eq!(deg["properties"]["AA"]["maximum"], 40.0);
        assert_eq!(deg["properties"]["PS"]["maximum"], 80.0);
        assert_eq!(deg["properties"]["PS"]["exclusiveMinimum"], 0);
        let range = resolve(
            &d,
            &d["components"]["schemas"]["SafeRange"]["properties"]["range_deg"],
        );
        assert_eq!(range["properties"]["AA"]["items"]["minimum"], -40.0);
        assert_eq!(range["properties"]["PS"]["items"]["maximum"], 80.0);
        // A patient's limits are sent as a range or as the symmetric shorthand.
        let input = resolve(
            &d,
            &d["components"]["schemas"]["NewPatient"]["properties"]["limits"],
        );
        // `Option<SafeRangeInput>`: utoipa wraps the reference in `oneOf: [null, $ref]`.
        let input = input["oneOf"]
            .as_array()
            .and_then(|a| a.iter().find(|x| x.get("$ref").is_some()))
            .map(|r| resolve(&d, r))
            .unwrap_or_else(|| panic!("{input}"));
        let forms: Vec<&Value> = input["oneOf"]
            .as_array()
            .unwrap_or_else(|| panic!("{input}"))
            .iter()
            .map(|f| &f["required"][0])
            .collect();
        assert_eq!(forms, [&json!("range_deg"), &json!("theta_max_deg")]);
        let speed = resolve(
            &d,
            &d["components"]["schemas"]["SessionBounds"]["properties"]["theta_v_max_deg_s"],
        );
        assert_eq!(speed["properties"]["AA"]["maximum"], 200.0);
        let ns = &d["components"]["schemas"]["NewSession"]["properties"]["duration_s"];
        assert_eq!(
            (ns["minimum"].as_f64(), ns["maximum"].as_f64()),
            (Some(1.0), Some(1800.0))
        );
    }

    /// Every link names an operation the document has, with an `{id}` parameter.
    #[test]
    fn links_lead_to_operations_that_take_the_id() {
        let d = doc();
        let mut ops = std::collections::BTreeMap::new();
        for (path, o) in d["paths"].as_object().unwrap() {
            for op in o.as_object().unwrap().values() {
                ops.insert(op["operationId"].as_str().unwrap().to_owned(), path.clone());
            }
        }
        let mut n = 0;
        for (path, _, _, targets) in LINKS {
            for t in *targets {
                let p = ops
                    .get(*t)
                    .unwrap_or_else(|| panic!("{path}: no operation {t}"));
                assert!(p.contains("{id}"), "{t}: {p}");
                n += 1;
            }
        }
        assert_eq!(n, 16);
    }

    /// Every error is declared as a problem document; every route but the public ones declares
    /// 401, every route with a body 415 and 422, every route with a path parameter 400 and 404;
    /// operation ids are unique.
    #[test]
    fn every_error_is_a_declared_problem_document() {
        let d = doc();
        let mut ids = std::collections::BTreeSet::new();
        for (path, ops) in d["paths"].as_object().unwrap() {
            for (method, op) in ops.as_object().unwrap() {
                let at = format!("{method} {path}");
                let id = op["operationId"].as_str().unwrap_or_else(|| panic!("{at}"));
                assert!(ids.insert(id.to_owned()), "{at}: operationId {id} twice");
                let r = op["responses"].as_object().unwrap();
                for (status, resp) in r {
                    if status.starts_with('4') || status.starts_with('5') {
                        let c = resp["content"].as_object().unwrap();
                        assert_eq!(
                            c.keys().collect::<Vec<_>>(),
                            ["application/problem+json"],
                            "{at} {status}"
                        );
                        assert_eq!(
                            c["application/problem+json"]["schema"]["$ref"],
                            "#/components/schemas/Problem",
                            "{at} {status}"
                        );
                    }
                }
                // Login answers 401 for a wrong password, but not for a missing token.
                let public = ["/auth/login", "/healthz", "/metrics"].contains(&path.as_str());
                assert!(public || r.contains_key("401"), "{at}");
                if op.get("requestBody").is_some() {
                    for s in ["400", "415", "422"] {
                        assert!(r.contains_key(s), "{at}: {s}");
                    }
                }
                if path.contains('{') {
                    for s in ["400", "404"] {
                        assert!(r.contains_key(s), "{at}: {s}");
                    }
                }
            }
        }
    }
}
