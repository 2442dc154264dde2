//! Storage (DESIGN §7): sqlx's `Any` driver on one of two backends, SQLite in WAL mode (the
//! embedded default, a file) or PostgreSQL (`--db postgres://…`), with the migrations of
//! `migrations/sqlite` or `migrations/postgres` applied at open. Every SQL statement of the
//! server lives in this module and nowhere else, and one text serves both backends: `$N`
//! parameters, times as RFC 3339 UTC text, JSON as text, integers as BIGINT, sums cast to
//! BIGINT, booleans never read back (counted instead). Where the two must differ (a write
//! transaction, a WAL checkpoint) the store asks [`Store::backend`].

pub mod audit;
pub mod audit_queue;
pub mod backup;
pub mod compact;
pub mod envelope;
pub mod lock;
pub mod patients;
pub mod robots;
pub mod samples;
pub mod sessions;
pub mod space;
pub mod users;

use sqlx::any::{AnyConnectOptions, AnyPoolOptions};
use sqlx::{AnyPool, Executor};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;

/// A storage error. The message is for the server's log, never for a client.
pub type Error = sqlx::Error;

/// The database server behind a store.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// The database.
#[derive(Clone)]
pub struct Store {
    pool: AnyPool,
    backend: Backend,
    /// One server per SQLite file: held while any clone of the store lives.
    _lock: Option<Arc<lock::DbLock>>,
    /// The SQLite database file (`None` in memory and on PostgreSQL).
    file: Option<PathBuf>,
    /// Bytes kept free beyond what a session needs ([`space`]).
    min_free: u64,
}

/// The PostgreSQL advisory lock a read-then-write transaction holds ([`Store::write`]):
/// "carpalw" in ASCII.
const WRITE_LOCK_KEY: i64 = 0x0063_6172_7061_6c77;

/// Where `--db` points.
#[derive(Debug, PartialEq)]
pub enum Target {
    /// A SQLite database: the sqlx URL to open and the file (`None` in memory).
    Sqlite { url: String, file: Option<PathBuf> },
    /// A PostgreSQL server: its URL.
    Postgres { url: String },
}

/// Where `--db` points: a PostgreSQL URL when it starts with `postgres://` or
/// `postgresql://`; an sqlx SQLite URL when it starts with `sqlite:` (`sqlite://file.db?mode=rwc`);
/// otherwise a file name, taken as it is (spaces, `%`, `?` and all).
pub fn target(db: &Path) -> Result<Target, String> {
    let s = db.to_string_lossy();
    if s.starts_with("postgres://") || s.starts_with("postgresql://") {
        return Ok(Target::Postgres {
            url: s.into_owned(),
        });
    }
    let (url, file) = if s.starts_with("sqlite:") {
        let opts = sqlx::sqlite::SqliteConnectOptions::from_str(&s)
            .map_err(|e| format!("bad database URL {s}: {e}"))?;
        let file = opts.get_filename().to_owned();
        let name = file.to_string_lossy();
        let on_disk = !(name.is_empty()
            || name.starts_with(":memory:")
            || name.starts_with("file:")
            || s.contains("mode=memory"));
        let url = if s.contains("mode=") {
            s.into_owned()
        } else {
            format!("{s}{}mode=rwc", if s.contains('?') { '&' } else { '?' })
        };
        (url, on_disk.then_some(file))
    } else {
        // SQLite reads a name starting with `file:` as a URI: keep it a name.
        let file = if s.starts_with("file:") {
            Path::new(".").join(db)
        } else {
            db.to_owned()
        };
        let abs = std::path::absolute(&file)
            .map_err(|e| format!("cannot resolve the database file {}: {e}", file.display()))?;
        // Every byte but the unreserved ones and `/` percent-encoded: sqlx decodes the path.
        const PATH: &percent_encoding::AsciiSet = &percent_encoding::NON_ALPHANUMERIC
            .remove(b'/')
            .remove(b'-')
            .remove(b'_')
            .remove(b'.')
            .remove(b'~');
        let encoded = percent_encoding::percent_encode(abs.as_os_str().as_encoded_bytes(), PATH);
        (format!("sqlite://{encoded}?mode=rwc"), Some(file))
    };
    Ok(Target::Sqlite { url, file })
}

impl Target {
    /// The target as it may be logged: a PostgreSQL URL without its password.
    pub fn display(&self) -> String {
        match self {
            Target::Sqlite { file: Some(f), .. } => f.display().to_string(),
            Target::Sqlite { url, .. } => url.clone(),
            Target::Postgres { url } => redact(url),
        }
    }
}

/// A PostgreSQL URL with its password (in the user part, or a `password=` parameter) replaced
/// by `***`.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_owned();
    };
    let host_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let mut out = match rest[..host_end].rfind('@') {
        Some(at) => match rest[..at].find(':') {
            Some(colon) => format!("{scheme}://{}:***{}", &rest[..colon], &rest[at..]),
            None => url.to_owned(),
        },
        None => url.to_owned(),
    };
    if let Some(q) = out.find('?') {
        let query: Vec<String> = out[q + 1..]
            .split('&')
            .map(|kv| match kv.split_once('=') {
                Some((k, _)) if k.eq_ignore_ascii_case("password") => format!("{k}=***"),
                _ => kv.to_owned(),
            })
            .collect();
        out = format!("{}?{}", &out[..q], query.join("&"));
    }
    out
}

/// Now, as stored: RFC 3339 in UTC with millisecond precision.
pub fn now() -> String {
    format_time(time::OffsetDateTime::now_utc())
}

/// A time as stored: RFC 3339, UTC, always with milliseconds, so that text order is time order.
pub fn format_time(t: time::OffsetDateTime) -> String {
    const FORMAT: &[time::format_description::BorrowedFormatItem<'_>] = time::macros::format_description!(
        "[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z"
    );
    t.to_offset(time::UtcOffset::UTC)
        .format(FORMAT)
        .unwrap_or_default()
}

/// Parse an RFC 3339 time (any offset) into the stored form.
pub fn parse_time(s: &str) -> Option<String> {
    time::OffsetDateTime::parse(s, &time::format_description::well_known::Rfc3339)
        .ok()
        .map(format_time)
}

/// Whether `e` is a unique-constraint violation (a duplicate code or user name).
pub fn is_unique_violation(e: &Error) -> bool {
    e.as_database_error()
        .is_some_and(|d| d.is_unique_violation())
}

impl Store {
    /// A store on a fresh database in a temporary folder, which lives as long as the second
    /// value (for tests).
    #[cfg(test)]
    pub(crate) async fn temporary() -> (Store, tempfile::TempDir) {
        let dir = tempfile::tempdir().expect("a temporary folder");
        let s = Store::open(&dir.path().join("t.db"))
            .await
            .expect("a fresh database");
        (s, dir)
    }

    /// Open (creating if needed) the database `--db` names (see [`target`]), take a SQLite
    /// file's one-server lock ([`lock`]; on PostgreSQL each node holds its robot instead,
    /// [`Store::hold_robot`]), and apply the migrations.
    pub async fn open(path: &Path) -> Result<Store, String> {
        sqlx::any::install_default_drivers();
        let target = target(path)?;
        let name = target.display();
        let (url, backend, file) = match &target {
            Target::Sqlite { url, file } => (url.as_str(), Backend::Sqlite, file.clone()),
            Target::Postgres { url } => (url.as_str(), Backend::Postgres, None),
        };
        let opts = AnyConnectOptions::from_str(url)
            .map_err(|e| format!("bad database URL {name}: {e}"))?;
        // Before anything reads or writes the database.
        let lock = file.as_deref().map(lock::DbLock::acquire).transpose()?;
        let pool = AnyPoolOptions::new()
            .max_connections(match (backend, &file) {
                (Backend::Sqlite, Some(_)) => 4,
                // The `Any` driver opens each connection from the URL afresh, and an in-memory
                // URL would give each a database of its own.
                (Backend::Sqlite, None) => 1,
                (Backend::Postgres, _) => 8,
            })
            .after_connect(move |conn, _| {
                Box::pin(async move {
                    // A write waits at most 5 s for another's lock, then fails (and a session
                    // faults) rather than hanging. On SQLite, with WAL, NORMAL loses nothing
                    // when the process dies; only an OS crash can lose the last transactions.
                    conn.execute(match backend {
                        Backend::Sqlite => {
                            "PRAGMA journal_mode = WAL; PRAGMA synchronous = NORMAL; \
                             PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 5000;"
                        }
                        Backend::Postgres => "SET lock_timeout = '5s'",
                    })
                    .await?;
                    Ok(())
                })
            })
            .connect_with(opts)
            .await
            .map_err(|e| format!("cannot open the database {name}: {e}"))?;
        let migrated = match backend {
            Backend::Sqlite => sqlx::migrate!("../migrations/sqlite").run(&pool).await,
            Backend::Postgres => sqlx::migrate!("../migrations/postgres").run(&pool).await,
        };
        migrated.map_err(|e| format!("cannot migrate the database {name}: {e}"))?;
        let store = Store {
            pool,
            backend,
            _lock: lock.map(Arc::new),
            file,
            min_free: space::DEFAULT_MIN_FREE_MIB << 20,
        };
        // Chunks written before the compact encoding (migration 0009).
        let converted = store
            .convert_chunks(|done, total| {
                if done % 1024 < samples::CONVERT_BATCH || done == total {
                    tracing::info!(
                        "converting sample chunks to the compact encoding: {done} of {total}"
                    );
                }
            })
            .await
            .map_err(|e| format!("cannot convert the samples of {name}: {e}"))?;
        if converted > 0 {
            tracing::info!(
                "{converted} sample chunks converted; the file shrinks only after `VACUUM` \
                 (see docs/storage.md)"
            );
        }
        Ok(store)
    }

    /// Keep `mib` MiB free beyond what a session needs (`--min-free-mib`).
    pub fn with_min_free_mib(mut self, mib: u64) -> Store {
        self.min_free = mib.saturating_mul(1 << 20);
        self
    }

    /// Whether the database's file system has room for a session of `duration_s` (see
    /// [`space`]); the refusal says how much is free and how much is needed.
    pub fn check_space(&self, duration_s: f64) -> Result<(), String> {
        let Some(file) = &self.file else {
            return Ok(());
        };
        let need = space::needed(duration_s, self.min_free);
        let free = space::free_bytes(file)
            .map_err(|e| format!("cannot read the database's free space: {e}"))?;
        if free < need {
            return Err(format!(
                "not enough free space for the session's samples: {:.0} MiB free where the \
                 database is, {:.0} MiB needed for {duration_s} s (twice {:.2} MiB/s, plus \
                 {:.0} MiB kept free)",
                space::mib(free),
                space::mib(need),
                space::mib(space::BYTES_PER_S),
                space::mib(self.min_free)
            ));
        }
        Ok(())
    }

    /// The connection pool, for this module's submodules.
    fn pool(&self) -> &AnyPool {
        &self.pool
    }

    /// Which database server this is.
    pub fn backend(&self) -> Backend {
        self.backend
    }

    /// A transaction that writes, holding the database's write lock from its start: SQLite's
    /// `BEGIN IMMEDIATE` (a deferred transaction that reads first and then writes fails with
    /// SQLITE_BUSY_SNAPSHOT, no busy wait, when another connection wrote in between), and on
    /// PostgreSQL a transaction-level advisory lock that serialises these read-then-write
    /// transactions as SQLite does.
    async fn write(&self) -> Result<sqlx::Transaction<'static, sqlx::Any>, Error> {
        match self.backend {
            Backend::Sqlite => self.pool.begin_with("BEGIN IMMEDIATE").await,
            Backend::Postgres => {
                let mut tx = self.pool.begin().await?;
                sqlx::query("SELECT pg_advisory_xact_lock($1)")
                    .bind(WRITE_LOCK_KEY)
                    .execute(&mut *tx)
                    .await?;
                Ok(tx)
            }
        }
    }

    /// Close every connection (checkpoints the WAL).
    pub async fn close(&self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_postgres_url_is_postgres_and_its_password_is_never_shown() {
        assert_eq!(
            redact("postgres://u@h/db?sslmode=require&password=secret&x=1"),
            "postgres://u@h/db?sslmode=require&password=***&x=1"
        );
        for url in [
            "postgres://u:secret@db.clinic/carpal",
            "postgresql://u:secret@h:5433/c?x=1",
        ] {
            let t = target(Path::new(url)).unwrap();
            assert_eq!(t, Target::Postgres { url: url.into() });
            let shown = t.display();
            assert!(!shown.contains("secret"), "{shown}");
            assert!(shown.contains("u:***@"), "{shown}");
        }
        // No password, a socket in the query, an `@` in a path or query: shown as it is.
        for url in [
            "postgres://carpal@localhost/db?host=/tmp/x",
            "postgres:///db?host=/a@b",
        ] {
            assert_eq!(redact(url), url);
        }
        // A name that merely contains the word is a SQLite file.
        assert!(matches!(
            target(Path::new("my-postgres://.db")).unwrap(),
            Target::Sqlite { file: Some(_), .. }
        ));
    }

    #[tokio::test]
    async fn db_is_a_file_name_not_a_url_unless_it_says_sqlite() {
        let dir = tempfile::tempdir().unwrap();
        let name = dir.path().join("sp ace%20.db");
        let s = Store::open(&name).await.unwrap();
        s.close().await;
        let mut files: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        files.sort();
        assert!(
            files.iter().any(|f| f == "sp ace%20.db"),
            "created {files:?}"
        );
        assert!(
            !files.iter().any(|f| f == "sp ace .db"),
            "created {files:?}"
        );
        // An explicit URL is still a URL.
        let url = format!("sqlite://{}", dir.path().join("u%41.db").display());
        let s = Store::open(Path::new(&url)).await.unwrap();
        s.close().await;
        assert!(dir.path().join("uA.db").exists(), "{url}");
    }
}
