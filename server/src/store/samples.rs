//! Full-rate samples in chunks: one row per up to [`CHUNK`] consecutive periods, written at
//! least once a second while a session runs, so a crash loses at most the last second.
//! Sample i of a chunk is period k0 + i.
//!
//! A chunk's `data` is in the encoding its `format` names:
//! - 1 (before issue 15): [`FIELDS`] little-endian f64 per sample, in this order: t (s), then
//!   per joint FE, AA, PS: θd (deg), θ (deg), θ̇ (deg/s), e1 (deg), e2 (deg/s), u = ΔP (bar),
//!   D̂ (deg/s²) ([`encode_v1`], [`decode_v1`]);
//! - 2: the same channels in the compact encoding of [`super::compact`], bit-exact but for u
//!   and D̂, which it keeps to f32.
//!
//! Format 1 chunks are converted to format 2 when the store opens ([`Store::convert_chunks`]).

use super::compact::{self, CodecError};
use super::{Error, Store};
use crate::rt::control::Sample;

/// Samples per chunk: one second at 1 kHz.
pub const CHUNK: usize = 1000;
/// f64 values per sample.
pub const FIELDS: usize = 1 + 7 * 3;

/// Encode samples in format 1 (tests and the conversion's tests: the server writes format 2).
pub fn encode_v1(samples: &[Sample]) -> Vec<u8> {
    let mut out = Vec::with_capacity(samples.len() * FIELDS * 8);
    for s in samples {
        out.extend_from_slice(&s.t_s.to_le_bytes());
        for col in s.columns() {
            for x in col {
                out.extend_from_slice(&x.to_le_bytes());
            }
        }
    }
    out
}

/// Decode a format 1 chunk whose first sample is period `k0`. Trailing bytes that do not make
/// a whole sample are ignored.
pub fn decode_v1(k0: u64, data: &[u8]) -> Vec<Sample> {
    data.chunks_exact(FIELDS * 8)
        .enumerate()
        .map(|(i, rec)| {
            let f =
                |n: usize| f64::from_le_bytes(rec[n * 8..n * 8 + 8].try_into().unwrap_or([0; 8]));
            Sample::from_channels(k0 + i as u64, f)
        })
        .collect()
}

/// One stored chunk.
#[derive(sqlx::FromRow)]
pub struct Chunk {
    /// Chunk number within the session, from 0.
    pub seq: i64,
    /// Period of its first sample.
    pub k0: i64,
    /// Samples in it.
    pub n: i64,
    /// Its encoding (1 or [`compact::FORMAT`]).
    pub format: i64,
    /// The encoded samples.
    pub data: Vec<u8>,
}

impl Chunk {
    /// Its samples; a chunk that does not decode is a storage error, never a silent gap.
    pub fn samples(&self) -> Result<Vec<Sample>, Error> {
        let k0 = self.k0 as u64;
        match self.format {
            1 => Ok(decode_v1(k0, &self.data)),
            compact::FORMAT => compact::decode(k0, self.n.max(0) as usize, &self.data)
                .map_err(|e| Error::Decode(Box::new(e))),
            f => Err(Error::Decode(Box::new(CodecError::new(format!(
                "chunk {} is in format {f}, which this server does not know",
                self.seq
            ))))),
        }
    }
}

/// Samples encoded for storage ([`compact::encode`], a few ms at zstd level 19): encoded once,
/// off the async threads, and stored as often as a retry needs.
pub struct Packed {
    k0: i64,
    n: i64,
    data: Vec<u8>,
}

impl Packed {
    /// Encode consecutive samples.
    pub fn new(samples: &[Sample]) -> Packed {
        Packed {
            k0: samples.first().map_or(0, |s| s.k as i64),
            n: samples.len() as i64,
            data: compact::encode(samples),
        }
    }

    /// Samples in it.
    pub fn samples(&self) -> i64 {
        self.n
    }
}

/// Format 1 chunks converted per transaction at start-up.
pub const CONVERT_BATCH: i64 = 64;

impl Store {
    /// Store chunk `seq` of a session's samples.
    pub async fn insert_chunk(
        &self,
        session_id: i64,
        seq: i64,
        chunk: &Packed,
    ) -> Result<(), Error> {
        sqlx::query(
            "INSERT INTO sample_chunks (session_id, seq, k0, n, format, data) \
             VALUES ($1, $2, $3, $4, $5, $6)",
        )
        .bind(session_id)
        .bind(seq)
        .bind(chunk.k0)
        .bind(chunk.n)
        .bind(compact::FORMAT)
        .bind(&chunk.data)
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// Up to `n` chunks of a session from chunk number `from_seq` on, in order.
    pub async fn chunks(
        &self,
        session_id: i64,
        from_seq: i64,
        n: i64,
    ) -> Result<Vec<Chunk>, Error> {
        sqlx::query_as(
            "SELECT seq, k0, n, format, data FROM sample_chunks \
             WHERE session_id = $1 AND seq >= $2 ORDER BY seq LIMIT $3",
        )
        .bind(session_id)
        .bind(from_seq)
        .bind(n)
        .fetch_all(self.pool())
        .await
    }

    /// Convert every format 1 chunk to format 2, [`CONVERT_BATCH`] per transaction (so a
    /// conversion cut off goes on at the next start), checking that each decodes to its
    /// original (u and D̂ to f32, [`compact::as_stored`]) before it replaces it.
    /// `progress(done, total)` after each batch. Returns the chunks converted.
    pub async fn convert_chunks(&self, mut progress: impl FnMut(i64, i64)) -> Result<i64, Error> {
        let total: i64 = sqlx::query_scalar("SELECT COUNT(*) FROM sample_chunks WHERE format = 1")
            .fetch_one(self.pool())
            .await?;
        let mut done = 0;
        while done < total {
            let mut tx = self.pool().begin().await?;
            let batch: Vec<(i64, i64, i64, Vec<u8>)> = sqlx::query_as(
                "SELECT session_id, seq, k0, data FROM sample_chunks WHERE format = 1 LIMIT $1",
            )
            .bind(CONVERT_BATCH)
            .fetch_all(&mut *tx)
            .await?;
            if batch.is_empty() {
                break;
            }
            for (session_id, seq, k0, data) in &batch {
                let samples = decode_v1(*k0 as u64, data);
                let packed = compact::encode(&samples);
                let back = compact::decode(*k0 as u64, samples.len(), &packed)
                    .map_err(|e| Error::Decode(Box::new(e)))?;
                if encode_v1(&back) != encode_v1(&compact::as_stored(&samples)) {
                    return Err(Error::Decode(Box::new(CodecError::new(format!(
                        "session {session_id} chunk {seq} does not convert bit for bit"
                    )))));
                }
                sqlx::query(
                    "UPDATE sample_chunks SET format = $1, n = $2, data = $3 \
                     WHERE session_id = $4 AND seq = $5",
                )
                .bind(compact::FORMAT)
                .bind(samples.len() as i64)
                .bind(packed)
                .bind(session_id)
                .bind(seq)
                .execute(&mut *tx)
                .await?;
            }
            tx.commit().await?;
            done += batch.len() as i64;
            progress(done, total);
        }
        Ok(done)
    }

    /// A bare completed session (with a bare patient) to store samples under, for the
    /// benchmarks (`benches/samples.rs`); its id.
    #[doc(hidden)]
    pub async fn bench_session(&self) -> Result<i64, Error> {
        let mut tag = [0u8; 4];
        getrandom::fill(&mut tag).map_err(|e| Error::Io(std::io::Error::other(e.to_string())))?;
        let patient: i64 = sqlx::query_scalar(
            "INSERT INTO patients (code, notes, limits, created_at, updated_at) \
             VALUES ($1, '', '{}', 'x', 'x') RETURNING id",
        )
        .bind(format!("BENCH-{}", hex::encode(tag)))
        .fetch_one(self.pool())
        .await?;
        sqlx::query_scalar(
            "INSERT INTO sessions (patient_id, trajectory, controller, params, duration_s, \
             bounds, scheduled_for, status, created_at) \
             VALUES ($1, '\"group2\"', 'dlfnn-ntsmc', '{}', 0, '{}', 'x', 'completed', 'x') \
             RETURNING id",
        )
        .bind(patient)
        .fetch_one(self.pool())
        .await
    }

    /// Copy SQLite's write-ahead log into the database file (as a clean shutdown does);
    /// nothing on PostgreSQL.
    pub async fn checkpoint(&self) -> Result<(), Error> {
        if self.backend() != super::Backend::Sqlite {
            return Ok(());
        }
        sqlx::query("PRAGMA wal_checkpoint(TRUNCATE)")
            .execute(self.pool())
            .await
            .map(|_| ())
    }

    /// Samples stored for a session.
    pub async fn sample_count(&self, session_id: i64) -> Result<i64, Error> {
        sqlx::query_scalar(
            "SELECT CAST(COALESCE(SUM(n), 0) AS BIGINT) FROM sample_chunks WHERE session_id = $1",
        )
        .bind(session_id)
        .fetch_one(self.pool())
        .await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_chunk_decodes_to_what_was_encoded() {
        let samples: Vec<Sample> = (0..5)
            .map(|i| {
                let x = i as f64;
                Sample {
                    k: 100 + i,
                    t_s: 0.1 + x * 1e-3,
                    theta_d_deg: [x, -x, 0.5],
                    theta_deg: [x + 0.1, 1.0, 2.0],
                    omega_deg_s: [3.0, 4.0, x * 7.0],
                    e1_deg: [0.1, 0.2, 0.3],
                    e2_deg_s: [-1.0, -2.0, -3.0],
                    u_bar: [1.5, -1.5, f64::MIN_POSITIVE],
                    d_hat_deg_s2: [1e6, -1e-6, 42.0],
                }
            })
            .collect();
        let bytes = encode_v1(&samples);
        assert_eq!(bytes.len(), 5 * FIELDS * 8);
        assert_eq!(decode_v1(100, &bytes), samples);
        // A torn tail is ignored, not misread.
        assert_eq!(decode_v1(100, &bytes[..bytes.len() - 3]), samples[..4]);
    }
}

#[cfg(test)]
mod conversion_tests {
    use super::*;
    use crate::session::recorder::session_summary;
    use carpal_control::controllers::ControllerKind;
    use carpal_control::plant::PlantParams;
    use carpal_control::sim::SimConfig;
    use carpal_control::trajectory::Trajectory;
    use serde_json::Value;

    /// Numbers of `a` and `b` side by side, with their paths.
    fn numbers(path: &str, a: &Value, b: &Value, out: &mut Vec<(String, f64, f64)>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                assert_eq!(
                    x.keys().collect::<Vec<_>>(),
                    y.keys().collect::<Vec<_>>(),
                    "{path}"
                );
                for (k, v) in x {
                    numbers(&format!("{path}.{k}"), v, &y[k], out);
                }
            }
            (Value::Array(x), Value::Array(y)) => {
                assert_eq!(x.len(), y.len(), "{path}");
                for (i, (v, w)) in x.iter().zip(y).enumerate() {
                    numbers(&format!("{path}[{i}]"), v, w, out);
                }
            }
            (Value::Number(x), Value::Number(y)) => {
                out.push((path.into(), x.as_f64().unwrap(), y.as_f64().unwrap()))
            }
            _ => assert_eq!(a, b, "{path}"),
        }
    }

    #[tokio::test]
    async fn format_1_chunks_convert_and_the_metrics_recomputed_from_them_are_the_stored_ones() {
        let (s, _dir) = Store::temporary().await;
        sqlx::query(
            "INSERT INTO patients (id, code, notes, limits, created_at, updated_at) \
             VALUES (1, 'P-1', '', '{}', 'x', 'x'); \
             INSERT INTO sessions (id, patient_id, trajectory, controller, params, duration_s, \
             bounds, scheduled_for, status, created_at) \
             VALUES (7, 1, '\"group1\"', 'dlfnn-ntsmc', '{}', 5, '{}', 'x', 'completed', 'x')",
        )
        .execute(s.pool())
        .await
        .unwrap();
        let samples = crate::rt::control::record_simulated(
            ControllerKind::DlfnnNtsmc,
            Trajectory::Group1,
            5.0,
            2,
        )
        .unwrap();
        // As a server before migration 0009 wrote them (the last chunk a partial one).
        for (seq, c) in samples.chunks(700).enumerate() {
            sqlx::query(
                "INSERT INTO sample_chunks (session_id, seq, k0, n, data) VALUES (7, $1, $2, $3, $4)",
            )
            .bind(seq as i64)
            .bind(c[0].k as i64)
            .bind(c.len() as i64)
            .bind(encode_v1(c))
            .execute(s.pool())
            .await
            .unwrap();
        }
        let n = samples.len() as i64;
        let config = SimConfig::new(
            PlantParams::nominal(),
            Trajectory::Group1,
            5.0,
            2,
            carpal_control::Bounds::PAPER,
        )
        .metrics_config();
        // A robot's share of D̂ as an assessment's replay gives it, so the resistance (from D̂) is
        // computed too.
        let share: [Vec<f64>; 3] =
            std::array::from_fn(|j| samples.iter().map(|x| 0.5 * x.d_hat_deg_s2[j]).collect());
        let before = session_summary(&s, 7, n, &config, Some(Some(&share)))
            .await
            .unwrap();

        let mut seen = Vec::new();
        assert_eq!(
            s.convert_chunks(|done, total| seen.push((done, total)))
                .await
                .unwrap(),
            8
        );
        assert_eq!(seen, [(8, 8)]);
        // Nothing is left to convert, and a second open converts nothing.
        assert_eq!(
            s.convert_chunks(|_, _| panic!("nothing to do"))
                .await
                .unwrap(),
            0
        );
        let chunks = s.chunks(7, 0, 100).await.unwrap();
        assert!(chunks.iter().all(|c| c.format == compact::FORMAT));
        let back: Vec<Sample> = chunks.iter().flat_map(|c| c.samples().unwrap()).collect();
        compact::assert_stored_as(&back, &samples, 700);
        let stored: usize = chunks.iter().map(|c| c.data.len()).sum();
        assert!(stored * 8 < samples.len() * FIELDS * 8, "{stored} bytes");

        let after = session_summary(&s, 7, n, &config, Some(Some(&share)))
            .await
            .unwrap();
        let (mut metrics, mut outcomes) = (Vec::new(), Vec::new());
        numbers(
            "metrics",
            before.0.as_ref().unwrap(),
            after.0.as_ref().unwrap(),
            &mut metrics,
        );
        numbers(
            "outcomes",
            before.1.as_ref().unwrap(),
            after.1.as_ref().unwrap(),
            &mut outcomes,
        );
        for (path, a, b) in metrics.iter().chain(&outcomes) {
            // u and D̂ are kept to f32: max |u| is the f32 nearest it, and the resistance (from
            // D̂) moves in its 7th digit; every other figure is the same to the bit.
            let tol = if path.ends_with("max_abs_u_bar") {
                f64::from(f32::EPSILON) * a.abs()
            } else if path.contains("resist") {
                1e-6 * a.abs().max(1e-9)
            } else {
                0.0
            };
            assert!((a - b).abs() <= tol, "{path}: {a} became {b}");
        }
        assert!(
            outcomes.iter().any(|(p, ..)| p.contains("resist")),
            "{outcomes:?}"
        );
    }
}
