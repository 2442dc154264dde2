//! `spawn_app()`: the real `carpal serve` process on port 0, a fresh SQLite file (or, with
//! `CARPAL_TEST_POSTGRES` set, a fresh PostgreSQL database), the simulated robot on the virtual
//! clock; and small HTTP and WebSocket helpers to talk to it.

use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// The admin password every test server starts with.
pub const ADMIN_PASSWORD: &str = "admin-password-1";

/// A running server.
pub struct App {
    child: Option<Child>,
    /// `http://127.0.0.1:PORT`.
    pub base: String,
    /// The database file.
    pub db: PathBuf,
    /// Keeps the database's folder alive.
    _dir: Option<tempfile::TempDir>,
    agent: ureq::Agent,
}

/// A response: status, content type and body (JSON when it parses, else a string).
#[derive(Debug)]
pub struct Reply {
    /// HTTP status.
    pub status: u16,
    /// `Content-Type`.
    pub content_type: String,
    /// `Set-Cookie`, if any.
    pub cookie: Option<String>,
    /// The body as text.
    pub text: String,
}

impl Reply {
    /// The body as JSON (panics if it is not).
    pub fn json(&self) -> Value {
        serde_json::from_str(&self.text).unwrap_or_else(|e| panic!("not JSON ({e}): {}", self.text))
    }

    /// Assert the status, returning the JSON body.
    #[track_caller]
    pub fn expect(&self, status: u16) -> Value {
        assert_eq!(self.status, status, "body: {}", self.text);
        if self.text.is_empty() {
            Value::Null
        } else {
            self.json()
        }
    }

    /// Assert a problem document with this status; returns its `detail`.
    #[track_caller]
    pub fn problem(&self, status: u16) -> String {
        assert_eq!(self.status, status, "body: {}", self.text);
        assert_eq!(
            self.content_type, "application/problem+json",
            "{}",
            self.text
        );
        let p = self.json();
        assert_eq!(p["status"], status);
        assert!(
            p["type"]
                .as_str()
                .unwrap_or("")
                .starts_with("urn:carpal:problem:"),
            "{p}"
        );
        p["detail"].as_str().unwrap_or("").to_owned()
    }
}

/// A fresh server on a new database.
pub fn spawn_app() -> App {
    let dir = tempfile::tempdir().expect("temp dir");
    let db = dir.path().join("carpal.db");
    let mut app = spawn_on(&db, &[]);
    app._dir = Some(dir);
    app
}

/// The PostgreSQL server the suite runs on instead of SQLite files, if any: the URL of a
/// database on it that the suite may create others from (`CARPAL_TEST_POSTGRES`; .ci/run sets
/// it to a throwaway cluster of tests/postgres/cluster.sh for its second e2e run).
pub fn postgres() -> Option<String> {
    std::env::var("CARPAL_TEST_POSTGRES")
        .ok()
        .filter(|s| !s.is_empty())
}

/// Whether a test about SQLite's own file (its lock file, its free space, its name, another
/// process's write lock on it) has nothing to check on this run: the suite runs on PostgreSQL.
/// It says so on stderr; the SQLite run checks it.
pub fn sqlite_only(test: &str) -> bool {
    let pg = postgres().is_some();
    if pg {
        eprintln!("{test}: about SQLite's file, checked on the SQLite run");
    }
    pg
}

/// `url` with its database name replaced by `name`.
fn with_database(url: &str, name: &str) -> String {
    let (head, query) = url
        .split_once('?')
        .map_or((url, None), |(h, q)| (h, Some(q)));
    let authority_end = head.find("://").map_or(0, |i| {
        i + 3 + head[i + 3..].find('/').unwrap_or(head.len() - i - 3)
    });
    let mut out = format!("{}/{name}", &head[..authority_end]);
    if let Some(q) = query {
        out = format!("{out}?{q}");
    }
    out
}

/// What `--db` is for the database at `db`: the file itself, or on PostgreSQL
/// ([`postgres`]) a database of its own named from the file's path, created on first use, so a
/// test that starts a server on `db` again finds the data it left there.
pub fn db_arg(db: &Path) -> std::ffi::OsString {
    let Some(admin) = postgres() else {
        return db.as_os_str().to_owned();
    };
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    db.hash(&mut h);
    let name = format!("carpal_e2e_{:016x}", h.finish());
    let url = with_database(&admin, &name);
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime")
        .block_on(async {
            use sqlx::Connection;
            let mut c = sqlx::PgConnection::connect(&admin)
                .await
                .expect("the test PostgreSQL server (CARPAL_TEST_POSTGRES) answers");
            let exists: Option<i32> =
                sqlx::query_scalar("SELECT 1 FROM pg_database WHERE datname = $1")
                    .bind(&name)
                    .fetch_optional(&mut c)
                    .await
                    .expect("pg_database");
            if exists.is_none() {
                sqlx::raw_sql(&format!("CREATE DATABASE {name}"))
                    .execute(&mut c)
                    .await
                    .expect("CREATE DATABASE");
            }
            c.close().await.ok();
        });
    url.into()
}

/// Run `sqlite` (on SQLite) or `postgres` (on PostgreSQL) on the database at `db`, with
/// `id` bound as `$1`, while no server holds it; the rows it changed.
pub fn execute_on(db: &Path, sqlite: &str, postgres: &str, id: i64) -> u64 {
    let arg = db_arg(db).to_string_lossy().into_owned();
    let pg = self::postgres().is_some();
    let url = if pg {
        arg
    } else {
        format!("sqlite://{}", db.display())
    };
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime")
        .block_on(async {
            use sqlx::Connection;
            sqlx::any::install_default_drivers();
            let mut c = sqlx::AnyConnection::connect(&url).await.expect("connect");
            let n = sqlx::query(if pg { postgres } else { sqlite })
                .bind(id)
                .execute(&mut c)
                .await
                .expect("execute")
                .rows_affected();
            c.close().await.ok();
            n
        })
}

/// A server on `db` (which may hold an earlier server's data), with `extra` arguments.
pub fn spawn_on(db: &Path, extra: &[&str]) -> App {
    spawn_with_clock(db, "virtual", extra)
}

/// A server on `db` with the given `--clock` (`wall` for a serial device).
pub fn spawn_with_clock(db: &Path, clock: &str, extra: &[&str]) -> App {
    let mut child = Command::new(env!("CARGO_BIN_EXE_carpal"))
        .args(["serve", "--bind", "127.0.0.1:0", "--clock", clock, "--db"])
        .arg(db_arg(db))
        .args(extra)
        .env("CARPAL_ADMIN_PASSWORD", ADMIN_PASSWORD)
        // Tests log in often from one address; tests/e2e/login_flood.rs sets the default (5)
        // again with --logins-per-minute.
        .env("CARPAL_LOGINS_PER_MINUTE", "100000")
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("carpal serve starts");
    let stdout = child.stdout.take().expect("stdout");
    let mut lines = BufReader::new(stdout).lines();
    let base = loop {
        let line = lines
            .next()
            .expect("carpal serve printed its address")
            .expect("stdout readable");
        if let Some(addr) = line.strip_prefix("listening on ") {
            break addr.to_owned();
        }
    };
    // Keep draining stdout so the server never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    let agent = ureq::Agent::config_builder()
        .http_status_as_error(false)
        .timeout_global(Some(Duration::from_secs(30)))
        .build()
        .into();
    App {
        child: Some(child),
        base,
        db: db.to_owned(),
        _dir: None,
        agent,
    }
}

impl App {
    fn url(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.base)
    }

    fn reply(r: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Reply {
        let mut r = r.expect("the request completes");
        let header = |name: &str| {
            r.headers()
                .get(name)
                .and_then(|v| v.to_str().ok())
                .map(str::to_owned)
        };
        let content_type = header("content-type").unwrap_or_default();
        let cookie = header("set-cookie");
        Reply {
            status: r.status().as_u16(),
            content_type,
            cookie,
            text: r.body_mut().read_to_string().unwrap_or_default(),
        }
    }

    /// GET `path` from the server's root with extra headers: the status, the headers and the
    /// body as bytes (nothing decoded).
    pub fn get_bytes(
        &self,
        path: &str,
        headers: &[(&str, &str)],
    ) -> (u16, ureq::http::HeaderMap, Vec<u8>) {
        let mut req = self.agent.get(format!("{}{path}", self.base));
        for (k, v) in headers {
            req = req.header(*k, *v);
        }
        let mut r = req.call().expect("the request completes");
        let body = r
            .body_mut()
            .with_config()
            .limit(u64::MAX)
            .read_to_vec()
            .expect("body");
        (r.status().as_u16(), r.headers().clone(), body)
    }

    /// GET with an optional bearer token.
    pub fn get(&self, path: &str, token: Option<&str>) -> Reply {
        let mut req = self.agent.get(self.url(path));
        if let Some(t) = token {
            req = req.header("Authorization", format!("Bearer {t}"));
        }
        Self::reply(req.call())
    }

    /// A request with a raw body and content type.
    pub fn send_raw(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        content_type: &str,
        body: Vec<u8>,
    ) -> Reply {
        let mut req = ureq::http::Request::builder()
            .method(method)
            .uri(self.url(path))
            .header("Content-Type", content_type);
        if let Some(t) = token {
            req = req.header("Authorization", format!("Bearer {t}"));
        }
        Self::reply(self.agent.run(req.body(body).expect("request")))
    }

    /// A request with a JSON body (or none, for `Value::Null`).
    pub fn send(&self, method: &str, path: &str, token: Option<&str>, body: &Value) -> Reply {
        let bytes = if body.is_null() {
            Vec::new()
        } else {
            body.to_string().into_bytes()
        };
        self.send_raw(method, path, token, "application/json", bytes)
    }

    /// POST JSON.
    pub fn post(&self, path: &str, token: Option<&str>, body: &Value) -> Reply {
        self.send("POST", path, token, body)
    }

    /// Log in; returns the token.
    pub fn login(&self, username: &str, password: &str) -> String {
        let r = self.post(
            "/auth/login",
            None,
            &json!({"username": username, "password": password}),
        );
        r.expect(200)["token"].as_str().expect("token").to_owned()
    }

    /// Log in as the admin.
    pub fn admin(&self) -> String {
        self.login("admin", ADMIN_PASSWORD)
    }

    /// Create a user with `role` (as the admin) and log in as them.
    pub fn user(&self, name: &str, role: &str) -> String {
        let admin = self.admin();
        let pw = format!("{name}-password");
        self.post(
            "/users",
            Some(&admin),
            &json!({"username": name, "password": pw, "role": role}),
        )
        .expect(201);
        self.login(name, &pw)
    }

    /// Create the example patient; returns its id.
    pub fn patient(&self, token: &str, code: &str) -> i64 {
        let r = self.post("/patients", Some(token), &example_patient(code));
        r.expect(201)["id"].as_i64().expect("id")
    }

    /// Schedule a Group 1 session of `seconds` for `patient`; returns its id.
    pub fn schedule(&self, token: &str, patient: i64, seconds: f64) -> i64 {
        let r = self.post("/sessions", Some(token), &example_session(patient, seconds));
        let s = r.expect(201);
        assert_eq!(s["status"], "scheduled");
        s["id"].as_i64().expect("id")
    }

    /// Poll `GET /sessions/{id}` until `done(session)` (30 s at most).
    pub fn wait_session(&self, token: &str, id: i64, done: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self
                .get(&format!("/sessions/{id}"), Some(token))
                .expect(200);
            if done(&s) {
                return s;
            }
            assert!(t0.elapsed() < Duration::from_secs(30), "session {id}: {s}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Poll `GET /device` until `want(device)`; after 60 s fail with `what`.
    pub fn wait_device(&self, token: &str, what: &str, want: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let d = self.get("/device", Some(token)).expect(200);
            if want(&d) {
                return d;
            }
            assert!(t0.elapsed() < Duration::from_secs(60), "{what}: {d}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Open the live WebSocket with a bearer token.
    pub fn live(&self, token: &str) -> WebSocket<MaybeTlsStream<TcpStream>> {
        let url = format!("{}/api/v1/live", self.base.replace("http://", "ws://"));
        let mut req = url.into_client_request().expect("ws request");
        req.headers_mut().insert(
            "Authorization",
            format!("Bearer {token}").parse().expect("header"),
        );
        let (ws, _) = tungstenite::connect(req).expect("ws connects");
        if let MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_secs(10))).ok();
        }
        ws
    }

    /// Send a signal and wait for the process to end; returns whether it exited cleanly.
    pub fn signal_and_wait(&mut self, sig: i32) -> bool {
        let mut child = self.child.take().expect("running");
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(child.id() as i32, sig) };
        let t0 = Instant::now();
        loop {
            if let Some(status) = child.try_wait().expect("wait") {
                return status.success();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "the server did not exit"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for App {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A finished record's metrics: computed from its samples, with the metrics whose window the
/// samples do not reach null, never 0 (issue 13: e_m needs 5 s, RMSE, band and t_s more than
/// 10 s).
#[track_caller]
pub fn assert_metrics_as_far_as_it_ran(s: &Value) {
    let m = &s["metrics"]["FE"];
    assert!(m["max_abs_u_bar"].is_number(), "{s}");
    let ran_s = s["samples"].as_f64().unwrap() / 1000.0;
    assert_eq!(m["e_m_deg"].is_number(), ran_s >= 5.0, "{ran_s} s: {s}");
    for k in ["rmse_deg", "band_deg", "t_s_s"] {
        assert_eq!(m[k].is_number(), ran_s > 10.0, "{k}, {ran_s} s: {s}");
    }
}

/// A samples CSV without its first line, the comment (`# Carpal session ...`).
pub fn csv_table(text: &str) -> &str {
    assert!(
        text.starts_with("# Carpal session "),
        "{}",
        &text[..text.len().min(80)]
    );
    text.split_once('\n').map_or("", |(_, rest)| rest)
}

/// The example patient.
pub fn example_patient(code: &str) -> Value {
    json!({"code": code, "notes": "right wrist, post-stroke",
           "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                      "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})
}

/// The example session: Group 1, DLFNN-NTSMC, the paper's error bounds.
pub fn example_session(patient: i64, seconds: f64) -> Value {
    json!({"patient_id": patient, "trajectory": "group1", "controller": "dlfnn-ntsmc",
           "duration_s": seconds,
           "bounds": {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
                      "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}},
           "scheduled_for": "2030-01-12T10:00:00Z"})
}

/// Read text frames until `want(frame)` (10 s at most); returns every frame read.
pub fn frames_until(
    ws: &mut WebSocket<MaybeTlsStream<TcpStream>>,
    want: impl Fn(&Value) -> bool,
) -> Vec<Value> {
    let t0 = Instant::now();
    let mut seen = Vec::new();
    loop {
        assert!(
            t0.elapsed() < Duration::from_secs(10),
            "no such frame in {} frames",
            seen.len()
        );
        let msg = ws.read().unwrap_or_else(|e| {
            let kinds: Vec<String> = seen
                .iter()
                .map(|f: &Value| format!("{}:{}", f["type"], f["status"]))
                .collect();
            panic!("no frame ({e}) after {kinds:?}")
        });
        match msg {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).expect("frames are JSON");
                let hit = want(&v);
                seen.push(v);
                if hit {
                    return seen;
                }
            }
            Message::Close(_) => panic!("closed"),
            _ => {}
        }
    }
}

impl App {
    /// A request to `path` from the server's root (`/healthz`, `/api/v1/me`) with exactly these
    /// headers: no token and no content type unless they are among them.
    pub fn request(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: Vec<u8>,
    ) -> Reply {
        let mut req = ureq::http::Request::builder()
            .method(method)
            .uri(format!("{}{path}", self.base));
        for &(name, value) in headers {
            req = req.header(name, value);
        }
        Self::reply(self.agent.run(req.body(body).expect("request")))
    }
}

impl App {
    /// [`App::send_raw`] on a connection closed after the reply (`Connection: close`), with an
    /// optional content type. For requests the server refuses before it reads the body (401,
    /// 413, 415): it then drops the connection without saying so, and the next request on a
    /// pooled connection would fail.
    pub fn send_closing(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        content_type: Option<&str>,
        body: Vec<u8>,
    ) -> Reply {
        let bearer = token.map(|t| format!("Bearer {t}"));
        let mut headers = vec![("Connection", "close")];
        if let Some(b) = &bearer {
            headers.push(("Authorization", b));
        }
        if let Some(ct) = content_type {
            headers.push(("Content-Type", ct));
        }
        self.request(method, &format!("/api/v1{path}"), &headers, body)
    }
}

/// Another process's write transaction on the database, held until released or dropped: the
/// server can still read, but every write waits out its lock timeout (5 s, SQLite's busy
/// timeout or PostgreSQL's `lock_timeout`) and fails. On SQLite `BEGIN IMMEDIATE` (reads go on
/// under WAL); on PostgreSQL every table locked `IN EXCLUSIVE MODE` (which lets plain reads
/// through).
pub struct WriteLock {
    rt: tokio::runtime::Runtime,
    conn: Option<sqlx::AnyConnection>,
}

impl WriteLock {
    /// Take the lock on `db`; returns once it is held.
    pub fn take(db: &Path) -> WriteLock {
        use sqlx::Connection;
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        let url = match postgres() {
            Some(_) => db_arg(db).to_string_lossy().into_owned(),
            None => format!("sqlite://{}", db.display()),
        };
        let conn = rt.block_on(async {
            sqlx::any::install_default_drivers();
            let mut c = sqlx::AnyConnection::connect(&url)
                .await
                .expect("second connection");
            let lock = if postgres().is_some() {
                "BEGIN; LOCK TABLE users, tokens, patients, range_history, sessions, \
                 sample_chunks, audit IN EXCLUSIVE MODE"
            } else {
                "BEGIN IMMEDIATE"
            };
            // Tables are locked one by one, and a server transaction holding one of them
            // while it waits for another (a chunk insert checks its session's key) can
            // deadlock with us: PostgreSQL then cancels one side (40P01). When that is us,
            // roll back and take the locks again.
            for attempt in 1.. {
                match sqlx::raw_sql(lock).execute(&mut c).await {
                    Ok(_) => break,
                    Err(sqlx::Error::Database(e))
                        if e.code().as_deref() == Some("40P01") && attempt < 10 =>
                    {
                        sqlx::raw_sql("ROLLBACK")
                            .execute(&mut c)
                            .await
                            .expect("rollback after deadlock");
                    }
                    Err(e) => panic!("write lock: {e:?}"),
                }
            }
            c
        });
        WriteLock {
            rt,
            conn: Some(conn),
        }
    }

    /// Roll back and close the connection.
    pub fn release(mut self) {
        self.end();
    }

    fn end(&mut self) {
        use sqlx::Connection;
        if let Some(mut c) = self.conn.take() {
            self.rt.block_on(async {
                sqlx::raw_sql("ROLLBACK")
                    .execute(&mut c)
                    .await
                    .expect("rollback");
                c.close().await.expect("close");
            });
        }
    }
}

impl Drop for WriteLock {
    fn drop(&mut self) {
        self.end();
    }
}
