//! Patients: a pseudonymous code, free-text notes, the affected side and the safe range, with
//! the history of every change to the range.

use super::{Error, Store, now};
use crate::model::{SafeRange, Side};

/// A patient record.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct Patient {
    /// Patient id.
    pub id: i64,
    /// Pseudonymous code, unique.
    pub code: String,
    /// Free-text notes.
    pub notes: String,
    /// The affected side, if recorded.
    pub side: Option<Side>,
    /// The safe range the supervisor enforces in this patient's sessions and assessments;
    /// null until a therapist enters one or accepts an assessment's suggestion (no session can
    /// be scheduled until then).
    pub limits: Option<SafeRange>,
    /// Created (RFC 3339).
    pub created_at: String,
    /// Last changed (RFC 3339).
    pub updated_at: String,
}

impl Patient {
    /// The safe range, or why a session cannot have one.
    pub fn range(&self) -> Result<&SafeRange, String> {
        self.limits.as_ref().ok_or_else(|| {
            format!(
                "patient {} has no safe range yet: enter one (PATCH /patients/{}) or accept an \
                 assessment's suggested range",
                self.code, self.id
            )
        })
    }
}

/// One change to a patient's safe range.
#[derive(Clone, Debug, PartialEq, serde::Serialize, utoipa::ToSchema)]
pub struct RangeChange {
    /// Entry id.
    pub id: i64,
    /// Whose range.
    pub patient_id: i64,
    /// When (RFC 3339).
    pub at: String,
    /// Who (none for the server: the migration).
    pub user_id: Option<i64>,
    /// Why: `entered` (created or edited), `assessment:N` (its suggestion accepted) or
    /// `migration` (the range as it stood when the asymmetric range came in).
    pub source: String,
    /// The range before (null: none).
    pub old: Option<SafeRange>,
    /// The range after.
    pub new: Option<SafeRange>,
}

#[derive(sqlx::FromRow)]
struct Row {
    id: i64,
    code: String,
    notes: String,
    side: Option<String>,
    limits: String,
    created_at: String,
    updated_at: String,
}

#[derive(sqlx::FromRow)]
struct RangeRow {
    id: i64,
    patient_id: i64,
    at: String,
    user_id: Option<i64>,
    source: String,
    old: String,
    new: String,
}

fn decode<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, Error> {
    serde_json::from_str(s).map_err(|e| Error::Decode(Box::new(e)))
}

impl TryFrom<Row> for Patient {
    type Error = Error;
    fn try_from(r: Row) -> Result<Patient, Error> {
        Ok(Patient {
            id: r.id,
            code: r.code,
            notes: r.notes,
            side: match r.side.as_deref() {
                None => None,
                Some(s) => Some(
                    Side::parse(s).ok_or_else(|| Error::Decode(format!("bad side {s}").into()))?,
                ),
            },
            limits: decode(&r.limits)?,
            created_at: r.created_at,
            updated_at: r.updated_at,
        })
    }
}

const COLUMNS: &str = "id, code, notes, side, limits, created_at, updated_at";

/// Why a patient could not be deleted.
pub enum DeleteError {
    /// No such patient.
    NotFound,
    /// They have session history, which is kept.
    HasHistory(i64),
    /// Storage failed.
    Store(Error),
}

impl Store {
    /// Create a patient; a range given is the first entry of their range history, by `user_id`.
    pub async fn create_patient(
        &self,
        code: &str,
        notes: &str,
        side: Option<Side>,
        limits: Option<&SafeRange>,
        user_id: i64,
    ) -> Result<Patient, Error> {
        let t = now();
        let mut tx = self.write().await?;
        let row: Row = sqlx::query_as(&format!(
            "INSERT INTO patients (code, notes, side, limits, created_at, updated_at) \
             VALUES ($1, $2, $3, $4, $5, $6) RETURNING {COLUMNS}"
        ))
        .bind(code)
        .bind(notes)
        .bind(side.map(Side::as_str))
        .bind(json(&limits))
        .bind(&t)
        .bind(&t)
        .fetch_one(&mut *tx)
        .await?;
        let p = Patient::try_from(row)?;
        if p.limits.is_some() {
            record_range(&mut tx, p.id, &t, Some(user_id), "entered", None, p.limits).await?;
        }
        tx.commit().await?;
        Ok(p)
    }

    /// A patient by id.
    pub async fn patient(&self, id: i64) -> Result<Option<Patient>, Error> {
        let row: Option<Row> =
            sqlx::query_as(&format!("SELECT {COLUMNS} FROM patients WHERE id = $1"))
                .bind(id)
                .fetch_optional(self.pool())
                .await?;
        row.map(Patient::try_from).transpose()
    }

    /// A patient's program (JSON, an ordered list of exercises) and when it was last set;
    /// `None` if there is no such patient, `Some((None, _))` if they have no program.
    pub async fn program(
        &self,
        id: i64,
    ) -> Result<Option<(Option<serde_json::Value>, String)>, Error> {
        let row: Option<(Option<String>, String)> =
            sqlx::query_as("SELECT program, updated_at FROM patients WHERE id = $1")
                .bind(id)
                .fetch_optional(self.pool())
                .await?;
        row.map(|(p, at)| {
            let p = p
                .map(|p| serde_json::from_str(&p).map_err(|e| Error::Decode(Box::new(e))))
                .transpose()?;
            Ok((p, at))
        })
        .transpose()
    }

    /// Set a patient's program (`None` clears it), with its audit entry; false if there is no
    /// such patient.
    pub async fn set_program(
        &self,
        id: i64,
        program: Option<&serde_json::Value>,
        by: i64,
    ) -> Result<bool, Error> {
        let mut tx = self.pool().begin().await?;
        let at = now();
        let n = sqlx::query("UPDATE patients SET program = $1, updated_at = $2 WHERE id = $3")
            .bind(program.map(json))
            .bind(&at)
            .bind(id)
            .execute(&mut *tx)
            .await?
            .rows_affected();
        if n == 0 {
            return Ok(false);
        }
        sqlx::query(
            "INSERT INTO audit (at, user_id, action, target, detail) VALUES ($1, $2, $3, $4, $5)",
        )
        .bind(&at)
        .bind(by)
        .bind("set-program")
        .bind(format!("patient:{id}"))
        .bind(program.map(json))
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(true)
    }

    /// Patients whose code or notes contain `q` (case-insensitive, literally: `%` and `_` are
    /// characters, not wildcards; all without `q`), by code, with the total count before paging.
    pub async fn patients(
        &self,
        q: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> Result<(Vec<Patient>, i64), Error> {
        let pattern = format!("%{}%", like_literal(&q.unwrap_or("").to_lowercase()));
        let filter = r"WHERE lower(code) LIKE $1 ESCAPE '\' OR lower(notes) LIKE $1 ESCAPE '\'";
        let total: i64 = sqlx::query_scalar(&format!("SELECT COUNT(*) FROM patients {filter}"))
            .bind(&pattern)
            .fetch_one(self.pool())
            .await?;
        let rows: Vec<Row> = sqlx::query_as(&format!(
            "SELECT {COLUMNS} FROM patients {filter} ORDER BY code LIMIT $2 OFFSET $3"
        ))
        .bind(&pattern)
        .bind(limit)
        .bind(offset)
        .fetch_all(self.pool())
        .await?;
        let items = rows
            .into_iter()
            .map(Patient::try_from)
            .collect::<Result<_, _>>()?;
        Ok((items, total))
    }

    /// Replace a patient's code, notes, side and safe range; `None` if there is no such
    /// patient. A changed range goes into the range history with its old value, by `user_id`,
    /// for `source` (`entered`, `assessment:N`), in the same transaction.
    pub async fn update_patient(
        &self,
        p: &Patient,
        user_id: i64,
        source: &str,
    ) -> Result<Option<Patient>, Error> {
        self.update_patient_accepting(p, user_id, source, None)
            .await
            .map(|r| r.map(|(p, _)| p))
    }

    /// [`Store::update_patient`], and with `accepting` the assessment whose suggested range
    /// this is marked accepted, in the same transaction; the flag says whether it was (false:
    /// already accepted, and nothing changed).
    pub async fn update_patient_accepting(
        &self,
        p: &Patient,
        user_id: i64,
        source: &str,
        accepting: Option<i64>,
    ) -> Result<Option<(Patient, bool)>, Error> {
        let t = now();
        let mut tx = self.write().await?;
        let old: Option<String> = sqlx::query_scalar("SELECT limits FROM patients WHERE id = $1")
            .bind(p.id)
            .fetch_optional(&mut *tx)
            .await?;
        let Some(old) = old else { return Ok(None) };
        let old: Option<SafeRange> = decode(&old)?;
        if let Some(a) = accepting {
            let n = sqlx::query(
                "UPDATE sessions SET accepted_at = $1, accepted_by = $2 \
                 WHERE id = $3 AND accepted_at IS NULL",
            )
            .bind(&t)
            .bind(user_id)
            .bind(a)
            .execute(&mut *tx)
            .await?
            .rows_affected();
            if n == 0 {
                let current = self.patient(p.id).await?;
                return Ok(current.map(|c| (c, false)));
            }
        }
        let row: Row = sqlx::query_as(&format!(
            "UPDATE patients SET code = $1, notes = $2, side = $3, limits = $4, updated_at = $5 \
             WHERE id = $6 RETURNING {COLUMNS}"
        ))
        .bind(&p.code)
        .bind(&p.notes)
        .bind(p.side.map(Side::as_str))
        .bind(json(&p.limits))
        .bind(&t)
        .bind(p.id)
        .fetch_one(&mut *tx)
        .await?;
        if old != p.limits {
            record_range(&mut tx, p.id, &t, Some(user_id), source, old, p.limits).await?;
        }
        tx.commit().await?;
        Patient::try_from(row).map(|p| Some((p, true)))
    }

    /// Every change to patient `id`'s safe range, oldest first.
    pub async fn range_history(&self, id: i64) -> Result<Vec<RangeChange>, Error> {
        let rows: Vec<RangeRow> = sqlx::query_as(
            "SELECT id, patient_id, at, user_id, source, old, new FROM range_history \
             WHERE patient_id = $1 ORDER BY id",
        )
        .bind(id)
        .fetch_all(self.pool())
        .await?;
        rows.into_iter()
            .map(|r| {
                Ok(RangeChange {
                    id: r.id,
                    patient_id: r.patient_id,
                    at: r.at,
                    user_id: r.user_id,
                    source: r.source,
                    old: decode(&r.old)?,
                    new: decode(&r.new)?,
                })
            })
            .collect()
    }

    /// Delete a patient who has no session history (cancelled sessions go with them).
    pub async fn delete_patient(&self, id: i64) -> Result<(), DeleteError> {
        // IMMEDIATE: the write lock from the start. A deferred transaction reads first and
        // then fails with SQLITE_BUSY_SNAPSHOT (517, "database is locked", no busy wait) when
        // another connection wrote in between: a 500 that schemathesis found.
        let mut tx = self.write().await.map_err(DeleteError::Store)?;
        let kept: i64 = sqlx::query_scalar(
            "SELECT COUNT(*) FROM sessions WHERE patient_id = $1 AND status <> 'cancelled'",
        )
        .bind(id)
        .fetch_one(&mut *tx)
        .await
        .map_err(DeleteError::Store)?;
        if kept > 0 {
            return Err(DeleteError::HasHistory(kept));
        }
        sqlx::query("DELETE FROM range_history WHERE patient_id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await
            .map_err(DeleteError::Store)?;
        sqlx::query("DELETE FROM sessions WHERE patient_id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await
            .map_err(DeleteError::Store)?;
        let n = sqlx::query("DELETE FROM patients WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await
            .map_err(DeleteError::Store)?
            .rows_affected();
        if n == 0 {
            return Err(DeleteError::NotFound);
        }
        tx.commit().await.map_err(DeleteError::Store)
    }
}

/// One entry of the range history, and the audit log's line for it.
async fn record_range(
    tx: &mut sqlx::AnyConnection,
    patient_id: i64,
    at: &str,
    user_id: Option<i64>,
    source: &str,
    old: Option<SafeRange>,
    new: Option<SafeRange>,
) -> Result<(), Error> {
    let (old, new) = (json(&old), json(&new));
    sqlx::query(
        "INSERT INTO range_history (patient_id, at, user_id, source, old, new) \
         VALUES ($1, $2, $3, $4, $5, $6)",
    )
    .bind(patient_id)
    .bind(at)
    .bind(user_id)
    .bind(source)
    .bind(&old)
    .bind(&new)
    .execute(&mut *tx)
    .await?;
    sqlx::query(
        "INSERT INTO audit (at, user_id, action, target, detail) VALUES ($1, $2, 'range', $3, $4)",
    )
    .bind(at)
    .bind(user_id)
    .bind(format!("patient:{patient_id}"))
    .bind(format!("{source}: {old} -> {new}"))
    .execute(&mut *tx)
    .await?;
    Ok(())
}

/// A value as JSON text (for the JSON columns).
pub(super) fn json<T: serde::Serialize>(v: &T) -> String {
    serde_json::to_string(v).unwrap_or_else(|_| "null".to_owned())
}

/// `s` as a LIKE pattern that matches exactly `s`: `\`, `%` and `_` each preceded by `\`
/// (the queries say `ESCAPE '\'`).
pub fn like_literal(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        if matches!(c, '\\' | '%' | '_') {
            out.push('\\');
        }
        out.push(c);
    }
    out
}
