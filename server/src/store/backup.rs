//! `carpal backup` and `carpal restore` (issue 15): a copy of the database taken while the
//! server runs, and a database made again from one.
//!
//! - SQLite: `VACUUM INTO` the backup file, on a connection of its own: one read transaction,
//!   so the copy is the database as it was at one moment (WAL readers do not block the server's
//!   writes, nor it them), compacted. Restoring copies it to a new database file (never over
//!   one that exists) and opens it once, which applies the migrations of a newer server.
//! - PostgreSQL: `pg_dump --format=custom` of the database (a consistent snapshot, taken while
//!   the nodes write), and `pg_restore` into an empty database, then the migrations.
//!
//! A record running when the backup was taken is `running` in it; the first server on the
//! restored database marks it `interrupted`, with the samples the backup holds, as after a crash.

use super::{Store, Target, target};
use sqlx::{Connection, Executor};
use std::path::{Path, PathBuf};
use std::process::Command;

/// A PostgreSQL client program: on `PATH`, or in the newest `/usr/lib/postgresql/*/bin`.
fn pg_tool(name: &str) -> PathBuf {
    let on_path = std::env::var_os("PATH")
        .map(|p| {
            std::env::split_paths(&p)
                .map(|d| d.join(name))
                .find(|f| f.is_file())
        })
        .unwrap_or_default();
    on_path
        .or_else(|| {
            let mut dirs: Vec<PathBuf> = std::fs::read_dir("/usr/lib/postgresql")
                .ok()?
                .filter_map(|e| e.ok().map(|e| e.path().join("bin").join(name)))
                .filter(|f| f.is_file())
                .collect();
            dirs.sort();
            dirs.pop()
        })
        .unwrap_or_else(|| PathBuf::from(name))
}

fn run(mut cmd: Command, what: &str) -> Result<(), String> {
    let out = cmd
        .output()
        .map_err(|e| format!("cannot run {what} ({:?}): {e}", cmd.get_program()))?;
    if !out.status.success() {
        return Err(format!(
            "{what} failed ({}): {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        ));
    }
    Ok(())
}

/// Copy database `db` (as `--db` names it) to the new file `to`, while a server may run on
/// it. Returns what was done, for the user.
pub async fn backup(db: &Path, to: &Path) -> Result<String, String> {
    if to.exists() {
        return Err(format!(
            "{} exists: a backup is never written over a file",
            to.display()
        ));
    }
    let t = target(db)?;
    let name = t.display();
    match t {
        Target::Sqlite { url, file } => {
            let file = file.ok_or("an in-memory database has nothing to back up")?;
            if !file.exists() {
                return Err(format!("no database file {}", file.display()));
            }
            sqlx::any::install_default_drivers();
            // Never create the database: it must be there.
            let url = url.replace("mode=rwc", "mode=rw");
            let mut c = sqlx::AnyConnection::connect(&url)
                .await
                .map_err(|e| format!("cannot open {name}: {e}"))?;
            c.execute("PRAGMA busy_timeout = 5000")
                .await
                .map_err(|e| format!("{name}: {e}"))?;
            sqlx::query("VACUUM INTO $1")
                .bind(to.to_string_lossy().into_owned())
                .execute(&mut c)
                .await
                .map_err(|e| format!("cannot back up {name} to {}: {e}", to.display()))?;
            c.close().await.ok();
        }
        Target::Postgres { url } => {
            let mut cmd = Command::new(pg_tool("pg_dump"));
            cmd.args(["--format=custom", "--no-owner", "--file"])
                .arg(to)
                .arg(&url);
            run(cmd, "pg_dump")?;
        }
    }
    let size = std::fs::metadata(to).map(|m| m.len()).unwrap_or(0);
    Ok(format!(
        "backed up {name} to {} ({:.1} MiB)",
        to.display(),
        size as f64 / 1048576.0
    ))
}

/// Make database `db` (as `--db` names it: a SQLite file that does not exist yet, or an empty
/// PostgreSQL database) from backup `from`, and apply the migrations. Returns what was done.
pub async fn restore(from: &Path, db: &Path) -> Result<String, String> {
    if !from.is_file() {
        return Err(format!("no backup file {}", from.display()));
    }
    let t = target(db)?;
    let name = t.display();
    match &t {
        Target::Sqlite { file, .. } => {
            let file = file
                .as_ref()
                .ok_or("cannot restore into an in-memory database")?;
            if file.exists() {
                return Err(format!(
                    "{} exists: restore makes a new database file, never over one (move it \
                     away first)",
                    file.display()
                ));
            }
            let mut head = [0u8; 16];
            std::io::Read::read_exact(
                &mut std::fs::File::open(from).map_err(|e| format!("{}: {e}", from.display()))?,
                &mut head,
            )
            .map_err(|_| format!("{} is not a SQLite backup", from.display()))?;
            if &head != b"SQLite format 3\0" {
                return Err(format!(
                    "{} is not a SQLite backup (a PostgreSQL one restores into a postgres:// \
                     database)",
                    from.display()
                ));
            }
            let tmp = PathBuf::from(format!("{}.restoring", file.display()));
            std::fs::copy(from, &tmp).map_err(|e| format!("cannot copy the backup: {e}"))?;
            std::fs::rename(&tmp, file)
                .map_err(|e| format!("cannot put the database in place: {e}"))?;
        }
        Target::Postgres { url } => {
            sqlx::any::install_default_drivers();
            let mut c = sqlx::AnyConnection::connect(url)
                .await
                .map_err(|e| format!("cannot open {name}: {e}"))?;
            let tables: i64 = sqlx::query_scalar(
                "SELECT COUNT(*) FROM information_schema.tables WHERE table_schema = 'public'",
            )
            .fetch_one(&mut c)
            .await
            .map_err(|e| format!("{name}: {e}"))?;
            c.close().await.ok();
            if tables > 0 {
                return Err(format!(
                    "{name} is not empty ({tables} tables): restore into a new, empty database"
                ));
            }
            let mut cmd = Command::new(pg_tool("pg_restore"));
            cmd.args(["--no-owner", "--exit-on-error", "--dbname"])
                .arg(url)
                .arg(from);
            run(cmd, "pg_restore")?;
        }
    }
    // Open it as a server would: the migrations of this version, and its one-server lock.
    let store = Store::open(db).await?;
    store.close().await;
    Ok(format!("restored {} into {name}", from.display()))
}
