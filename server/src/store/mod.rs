//! Storage (DESIGN §7): sqlx on SQLite in WAL mode, the migrations of `migrations/` applied at
//! open. Every SQL statement of the server lives in this module and nowhere else; the SQL is
//! plain enough to run on PostgreSQL later (text times in RFC 3339 UTC, JSON as text).

pub mod audit;
pub mod audit_queue;
pub mod compact;
pub mod lock;
pub mod patients;
pub mod samples;
pub mod sessions;
pub mod space;
pub mod users;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::Arc;
use std::time::Duration;

/// A storage error. The message is for the server's log, never for a client.
pub type Error = sqlx::Error;

/// The database.
#[derive(Clone)]
pub struct Store {
    pool: SqlitePool,
    /// One server per database: held while any clone of the store lives.
    _lock: Option<Arc<lock::DbLock>>,
    /// The database file (`None` in memory).
    file: Option<PathBuf>,
    /// Bytes kept free beyond what a session needs ([`space`]).
    min_free: u64,
}

/// Where `--db` points: a file name, taken as it is (spaces, `%`, `?` and all), unless it
/// starts with `sqlite:`, which makes it an sqlx SQLite URL (`sqlite://file.db?mode=rwc`).
/// Returns the connect options and the database file (`None` for an in-memory database).
pub fn target(db: &Path) -> Result<(SqliteConnectOptions, Option<PathBuf>), String> {
    let s = db.to_string_lossy();
    if s.starts_with("sqlite:") {
        let opts =
            SqliteConnectOptions::from_str(&s).map_err(|e| format!("bad database URL {s}: {e}"))?;
        let file = opts.get_filename().to_owned();
        let name = file.to_string_lossy();
        let on_disk = !(name.is_empty()
            || name.starts_with(":memory:")
            || name.starts_with("file:")
            || s.contains("mode=memory"));
        Ok((opts, on_disk.then_some(file)))
    } else {
        // SQLite reads a name starting with `file:` as a URI: keep it a name.
        let file = if s.starts_with("file:") {
            Path::new(".").join(db)
        } else {
            db.to_owned()
        };
        Ok((SqliteConnectOptions::new().filename(&file), Some(file)))
    }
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

    /// Open (creating if needed) the database file at `path` (see [`target`]), take its
    /// one-server lock ([`lock`]), and apply the migrations.
    pub async fn open(path: &Path) -> Result<Store, String> {
        let (opts, file) = target(path)?;
        // Before anything reads or writes the database.
        let lock = file
            .as_deref()
            .map(lock::DbLock::acquire)
            .transpose()?
            .map(Arc::new);
        let opts = opts
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            // With WAL, NORMAL loses nothing when the process dies; only an OS crash can lose
            // the last transactions.
            .synchronous(SqliteSynchronous::Normal)
            .foreign_keys(true)
            .busy_timeout(Duration::from_secs(5));
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(opts)
            .await
            .map_err(|e| format!("cannot open the database {}: {e}", path.display()))?;
        sqlx::migrate!("../migrations")
            .run(&pool)
            .await
            .map_err(|e| format!("cannot migrate the database {}: {e}", path.display()))?;
        let store = Store {
            pool,
            _lock: lock,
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
            .map_err(|e| format!("cannot convert the samples of {}: {e}", path.display()))?;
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
    fn pool(&self) -> &SqlitePool {
        &self.pool
    }

    /// Close every connection (checkpoints the WAL).
    pub async fn close(&self) {
        self.pool.close().await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
