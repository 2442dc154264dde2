//! Cross-site request forgery (issue 11, defect 7) and `Cache-Control: no-store`: a state change
//! or WebSocket upgrade from another origin is refused with 403 and changes nothing, whatever
//! cookie it carries; every /api/ answer says `no-store`.

use crate::app::{App, spawn_app};
use tungstenite::client::IntoClientRequest;

/// The `carpal_session=…` pair of a fresh admin login.
fn admin_cookie(app: &App) -> String {
    format!("carpal_session={}", app.admin())
}

/// A body-less POST as a form on another site would send it: the cookie, a form content type,
/// and the origin headers given.
fn forged(app: &App, path: &str, cookie: &str, origin: &[(&str, &str)]) -> crate::app::Reply {
    let mut headers = vec![
        ("Cookie", cookie),
        ("Content-Type", "application/x-www-form-urlencoded"),
    ];
    headers.extend_from_slice(origin);
    app.request("POST", &format!("/api/v1{path}"), &headers, b"x=1".to_vec())
}

#[test]
fn a_cross_origin_form_post_with_the_cookie_changes_nothing() {
    let app = spawn_app();
    let admin = app.admin();
    let cookie = admin_cookie(&app);
    let patient = app.patient(&admin, "P-001");
    let session = app.schedule(&admin, patient, 10.0);
    let port = app.base.rsplit(':').next().unwrap().to_owned();
    let other_port = format!("http://127.0.0.1:{}", port.parse::<u16>().unwrap() ^ 1);
    let sources: [&[(&str, &str)]; 4] = [
        &[("Origin", "http://evil.example")],
        // Another port on the same host: SameSite=Strict does not cover it.
        &[("Origin", other_port.as_str())],
        &[("Sec-Fetch-Site", "cross-site")],
        &[("Sec-Fetch-Site", "same-site")],
    ];
    let cookie_token = cookie.trim_start_matches("carpal_session=").to_owned();
    for source in sources {
        for path in [
            format!("/sessions/{session}/start"),
            format!("/sessions/{session}/stop"),
            "/estop".to_owned(),
            "/device/reset".to_owned(),
            "/auth/logout".to_owned(),
        ] {
            let r = forged(&app, &path, &cookie, source);
            let d = r.problem(403);
            assert!(
                d.contains("may not change anything"),
                "{path} {source:?}: {d}"
            );
        }
        // A JSON body from there is refused the same way.
        let r = app.request(
            "POST",
            "/api/v1/patients",
            &[
                ("Cookie", cookie.as_str()),
                ("Content-Type", "application/json"),
                source[0],
            ],
            crate::app::example_patient("P-666")
                .to_string()
                .into_bytes(),
        );
        r.problem(403);
    }
    // Nothing moved, nothing latched, no one signed out, no patient made.
    let s = app
        .get(&format!("/sessions/{session}"), Some(&admin))
        .expect(200);
    assert_eq!(s["status"], "scheduled", "{s}");
    assert_eq!(
        app.get("/device", Some(&admin)).expect(200)["state"],
        "idle"
    );
    assert_eq!(app.get("/patients", Some(&admin)).expect(200)["total"], 1);
    app.get("/me", Some(&cookie_token)).expect(200);

    // From the server's own origin the same cookie acts (a browser sends Origin on a POST).
    let own = [
        ("Origin", app.base.as_str()),
        ("Sec-Fetch-Site", "same-origin"),
    ];
    let r = forged(&app, &format!("/sessions/{session}/start"), &cookie, &own);
    assert_eq!(r.status, 200, "{}", r.text);
    let r = forged(&app, "/estop", &cookie, &own);
    assert_eq!(r.status, 200, "{}", r.text);
    let s = app.wait_session(&admin, session, |s| s["status"] != "running");
    assert_eq!(s["reason"], "e-stop", "{s}");
    // A route that takes a JSON body refuses a form, even from its own origin.
    let r = app.request(
        "POST",
        "/api/v1/patients",
        &[
            ("Cookie", cookie.as_str()),
            ("Content-Type", "application/x-www-form-urlencoded"),
            own[0],
        ],
        b"code=P-002".to_vec(),
    );
    r.problem(415);
}

#[test]
fn a_websocket_upgrade_from_another_origin_is_refused() {
    let app = spawn_app();
    let admin = app.admin();
    let url = format!("{}/api/v1/live", app.base.replace("http://", "ws://"));
    let connect = |origin: &str| {
        let mut req = url.as_str().into_client_request().expect("ws request");
        let h = req.headers_mut();
        h.insert("Cookie", format!("carpal_session={admin}").parse().unwrap());
        h.insert("Origin", origin.parse().unwrap());
        tungstenite::connect(req)
    };
    match connect("http://evil.example") {
        Err(tungstenite::Error::Http(r)) => {
            assert_eq!(r.status(), 403);
            let body = String::from_utf8_lossy(r.body().as_deref().unwrap_or_default()).to_string();
            assert!(body.contains("may not change anything"), "{body}");
        }
        Err(e) => panic!("{e}"),
        Ok(_) => panic!("upgraded for a foreign origin"),
    }
    // Its own origin connects and is greeted.
    let (mut ws, _) = connect(&app.base).expect("same-origin upgrade");
    let hello = crate::app::frames_until(&mut ws, |f| f["type"] == "hello");
    assert_eq!(hello.len(), 1);
}

/// `Cache-Control` of a request's answer.
fn cache_control(app: &App, method: &str, path: &str, token: Option<&str>) -> (u16, String) {
    let agent: ureq::Agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .build()
        .into();
    let mut req = ureq::http::Request::builder()
        .method(method)
        .uri(format!("{}{path}", app.base));
    if let Some(t) = token {
        req = req.header("Authorization", format!("Bearer {t}"));
    }
    let r = agent.run(req.body(Vec::new()).unwrap()).expect("answer");
    let cc = r
        .headers()
        .get("cache-control")
        .and_then(|v| v.to_str().ok())
        .unwrap_or("")
        .to_owned();
    (r.status().as_u16(), cc)
}

#[test]
fn every_api_answer_says_no_store() {
    let app = spawn_app();
    let admin = app.admin();
    let patient = app.patient(&admin, "P-001");
    let session = app.schedule(&admin, patient, 10.0);
    for (method, path, token, status) in [
        ("GET", "/api/v1/me".to_owned(), Some(admin.as_str()), 200),
        (
            "GET",
            format!("/api/v1/patients/{patient}"),
            Some(&admin),
            200,
        ),
        ("GET", "/api/v1/patients?q=P".to_owned(), Some(&admin), 200),
        (
            "GET",
            format!("/api/v1/sessions/{session}"),
            Some(&admin),
            200,
        ),
        ("GET", "/api/v1/device".to_owned(), Some(&admin), 200),
        ("GET", "/api/v1/me".to_owned(), None, 401),
        ("GET", "/api/v1/no-such-route".to_owned(), Some(&admin), 404),
        ("GET", "/api/v1/patients/999".to_owned(), Some(&admin), 404),
        ("POST", "/api/v1/estop".to_owned(), Some(&admin), 200),
    ] {
        let (got, cc) = cache_control(&app, method, &path, token);
        assert_eq!(got, status, "{method} {path}");
        assert_eq!(cc, "no-store", "{method} {path} ({got})");
    }
}

#[test]
fn the_dashboards_files_are_versioned_and_kept_for_a_year_and_its_page_is_asked_for_each_time() {
    let app = spawn_app();
    let (status, h, index) = app.get_bytes("/", &[]);
    assert_eq!(status, 200);
    assert_eq!(h["cache-control"], "no-cache");
    let index = String::from_utf8(index).unwrap();
    let at = index
        .find("src=\"/v/")
        .expect("a versioned script in index.html");
    let script = index[at + 5..].split('"').next().unwrap().to_owned();
    assert!(script.ends_with("/js/app.js"), "{script}");
    let (status, h, body) = app.get_bytes(&script, &[]);
    assert_eq!(status, 200);
    assert_eq!(h["cache-control"], "public, max-age=31536000, immutable");
    // The same file as by its plain path, which is revalidated.
    let (_, h, plain) = app.get_bytes("/js/app.js", &[]);
    assert_eq!(body, plain);
    assert_eq!(h["cache-control"], "no-cache");
    // A module it imports, relative to it, is in the same version.
    let api = script.replace("/js/app.js", "/js/api.js");
    assert_eq!(app.get_bytes(&api, &[]).0, 200);
    // Another version is not served under this one's rules.
    assert_eq!(app.get_bytes("/v/0123456789abcdef/js/app.js", &[]).0, 404);
}

#[test]
fn answers_are_compressed_when_the_client_asks_and_decode_to_the_same_bytes() {
    use std::io::Read;
    let app = spawn_app();
    let token = app.admin();
    let bearer = format!("Bearer {token}");
    for path in ["/js/app.js", "/vendor/uPlot.esm.js", "/api/v1/openapi.json"] {
        let auth = [("Authorization", bearer.as_str())];
        let (status, h, plain) = app.get_bytes(path, &auth);
        assert_eq!(status, 200, "{path}");
        assert!(
            h.get("content-encoding").is_none(),
            "{path}: not asked, not compressed"
        );
        let ask = [auth[0], ("Accept-Encoding", "gzip")];
        let (status, h, gz) = app.get_bytes(path, &ask);
        assert_eq!(status, 200, "{path}");
        assert_eq!(h["content-encoding"], "gzip", "{path}");
        assert!(
            gz.len() * 2 < plain.len(),
            "{path}: {} of {} bytes",
            gz.len(),
            plain.len()
        );
        let mut decoded = Vec::new();
        flate2::read::GzDecoder::new(&gz[..])
            .read_to_end(&mut decoded)
            .unwrap();
        assert_eq!(decoded, plain, "{path}");
        let ask = [auth[0], ("Accept-Encoding", "br")];
        let (_, h, br) = app.get_bytes(path, &ask);
        assert_eq!(h["content-encoding"], "br", "{path}");
        assert!(br.len() * 2 < plain.len(), "{path}");
    }
    // A session's samples: gzip only (brotli at its default level is too slow for hundreds of
    // MB), even when brotli is offered too.
    let patient = app.patient(&token, "P-GZ");
    let id = app.schedule(&token, patient, 2.0);
    app.post(
        &format!("/sessions/{id}/start"),
        Some(&token),
        &serde_json::Value::Null,
    )
    .expect(200);
    app.wait_session(&token, id, |s| s["status"] == "completed");
    let ask = [
        ("Authorization", bearer.as_str()),
        ("Accept-Encoding", "gzip, br"),
    ];
    let (status, h, csv) = app.get_bytes(&format!("/api/v1/sessions/{id}/samples.csv"), &ask);
    assert_eq!(status, 200);
    assert_eq!(h["content-encoding"], "gzip", "{h:?}");
    let mut csv_plain = Vec::new();
    flate2::read::GzDecoder::new(&csv[..])
        .read_to_end(&mut csv_plain)
        .unwrap();
    assert!(csv_plain.starts_with(b"# Carpal session "));
    let ask = [
        ("Authorization", bearer.as_str()),
        ("Accept-Encoding", "br"),
    ];
    let (_, h, csv) = app.get_bytes(&format!("/api/v1/sessions/{id}/samples.csv"), &ask);
    assert!(h.get("content-encoding").is_none(), "{h:?}");
    assert_eq!(csv, csv_plain);
    // The live WebSocket still upgrades with compression asked for (browsers ask).
    use tungstenite::client::IntoClientRequest;
    let mut req = format!("{}/api/v1/live", app.base.replace("http://", "ws://"))
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("Authorization", bearer.parse().unwrap());
    req.headers_mut()
        .insert("Accept-Encoding", "gzip, br".parse().unwrap());
    let (_ws, res) = tungstenite::connect(req).expect("the upgrade survives compression");
    assert_eq!(res.status(), 101);
    assert!(res.headers().get("content-encoding").is_none());
}
