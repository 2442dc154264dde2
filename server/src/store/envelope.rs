//! A session's stored decimated series (issue 15): every channel's minimum and maximum per
//! [`PER`] samples, in the order they came, made once when the session ends. The report's plots
//! are coarser columns of it ([`Decimator::coarsen`], exactly what decimating the raw samples
//! at that width gives), and it is what a session keeps when retention removes its raw samples.
//!
//! Stored as one blob per session: the series (per column its first and last time, then per
//! channel its two values) as f64 little-endian, written as byte planes (every value's first
//! byte, then every value's second, …; neighbouring columns share their high bytes) and
//! compressed with zstd.

use super::{Error, Store};
use crate::rt::control::Sample;
use crate::session::decimate::Decimator;

/// Samples per stored column: 0.25 s at 1 kHz, so that a report's 1200-column plot of any
/// session of 5 minutes or more comes from the stored series (7 200 columns for 30 minutes);
/// about 4.3 kB per session-second before compression.
pub const PER: usize = 250;
/// Channels: the per-joint columns of [`Sample::COLUMNS`] for three joints.
pub const CHANNELS: usize = Sample::COLUMNS.len() * 3;
const ZSTD_LEVEL: i32 = 19;

/// A session's stored series.
pub struct Envelope {
    /// Samples it was made from.
    pub samples: i64,
    /// Its columns, [`PER`] samples each (the last may be partial).
    pub series: Decimator,
    /// When the raw samples were removed (RFC 3339 UTC), if they were.
    pub raw_removed_at: Option<String>,
}

/// Why a stored series cannot be read.
fn corrupt(what: &str) -> Error {
    Error::Decode(format!("stored decimated series: {what}").into())
}

/// Encode a series of [`CHANNELS`] channels.
pub fn encode(d: &Decimator) -> Vec<u8> {
    let values: Vec<f64> = d
        .t_s
        .iter()
        .chain(d.channels.iter().flatten())
        .copied()
        .collect();
    let mut planes = vec![0u8; values.len() * 8];
    for (i, v) in values.iter().enumerate() {
        for (b, byte) in v.to_le_bytes().into_iter().enumerate() {
            planes[b * values.len() + i] = byte;
        }
    }
    zstd::bulk::compress(&planes, ZSTD_LEVEL)
        .unwrap_or_else(|_| zstd::bulk::compress(&planes, 0).unwrap_or_default())
}

/// Decode a series of `columns` columns of `per` samples.
pub fn decode(per: usize, columns: usize, data: &[u8]) -> Result<Decimator, Error> {
    let n = 2 * columns * (1 + CHANNELS);
    let planes = zstd::bulk::decompress(data, n * 8).map_err(|e| corrupt(&format!("zstd: {e}")))?;
    if planes.len() != n * 8 {
        return Err(corrupt(&format!(
            "{} bytes for {columns} columns, not {}",
            planes.len(),
            n * 8
        )));
    }
    let values: Vec<f64> = (0..n)
        .map(|i| f64::from_le_bytes(std::array::from_fn(|b| planes[b * n + i])))
        .collect();
    if columns == 0 {
        return Ok(Decimator::with_per(per, CHANNELS));
    }
    let mut series = values.chunks(2 * columns).map(<[f64]>::to_vec);
    let t_s = series.next().unwrap_or_default();
    Ok(Decimator::from_columns(per, t_s, series.collect()))
}

/// Samples per column for a plot of `columns` columns of `total` samples: as few as fill them,
/// rounded up to a multiple of [`PER`] once that is at least [`PER`], so that the stored series
/// answers it exactly (finer plots, of short sessions, are read from the raw samples).
pub fn per_column(total: i64, columns: usize) -> usize {
    let per = (total.max(0) as usize).div_ceil(columns.max(1)).max(1);
    if per >= PER {
        per.div_ceil(PER) * PER
    } else {
        per
    }
}

impl Store {
    /// A session's raw samples decimated at `per` samples per column: (samples read, series).
    pub async fn decimate_raw(
        &self,
        session_id: i64,
        per: usize,
    ) -> Result<(i64, Decimator), Error> {
        let mut d = Decimator::with_per(per, CHANNELS);
        let (mut seq, mut samples) = (0, 0);
        loop {
            let chunks = self.chunks(session_id, seq, 10).await?;
            let Some(last) = chunks.last() else { break };
            seq = last.seq + 1;
            for c in &chunks {
                for s in c.samples()? {
                    d.push(s.t_s, s.columns().into_iter().flatten().copied());
                    samples += 1;
                }
            }
        }
        Ok((samples, d.finish()))
    }

    /// Make and store an ended session's series from its raw samples (none if it has no
    /// samples): when it ends, or the first time it is asked for.
    pub async fn make_envelope(&self, session_id: i64) -> Result<Option<Envelope>, Error> {
        let (samples, series) = self.decimate_raw(session_id, PER).await?;
        if samples == 0 {
            return Ok(None);
        }
        self.put_envelope(session_id, samples, &series).await?;
        Ok(Some(Envelope {
            samples,
            series,
            raw_removed_at: None,
        }))
    }

    /// When a session's raw samples were removed by retention (RFC 3339 UTC), if they were.
    pub async fn raw_removed_at(&self, session_id: i64) -> Result<Option<String>, Error> {
        let at: Option<Option<String>> = sqlx::query_scalar(
            "SELECT raw_removed_at FROM session_envelopes WHERE session_id = $1",
        )
        .bind(session_id)
        .fetch_optional(self.pool())
        .await?;
        Ok(at.flatten())
    }

    /// A session's stored series, if it has one.
    pub async fn envelope(&self, session_id: i64) -> Result<Option<Envelope>, Error> {
        type Row = (i64, i64, i64, Vec<u8>, Option<String>);
        let row: Option<Row> = sqlx::query_as(
            "SELECT samples, per, n_columns, data, raw_removed_at FROM session_envelopes \
             WHERE session_id = $1",
        )
        .bind(session_id)
        .fetch_optional(self.pool())
        .await?;
        let Some((samples, per, columns, data, raw_removed_at)) = row else {
            return Ok(None);
        };
        let series = decode(per.max(1) as usize, columns.max(0) as usize, &data)?;
        Ok(Some(Envelope {
            samples,
            series,
            raw_removed_at,
        }))
    }

    /// Store (or replace) a session's series, made from `samples` samples.
    pub async fn put_envelope(
        &self,
        session_id: i64,
        samples: i64,
        series: &Decimator,
    ) -> Result<(), Error> {
        sqlx::query(
            "INSERT INTO session_envelopes (session_id, samples, per, n_columns, data) \
             VALUES ($1, $2, $3, $4, $5) ON CONFLICT (session_id) DO UPDATE SET \
             samples = excluded.samples, per = excluded.per, n_columns = excluded.n_columns, \
             data = excluded.data",
        )
        .bind(session_id)
        .bind(samples)
        .bind(series.per_column() as i64)
        .bind(series.columns() as i64)
        .bind(encode(series))
        .execute(self.pool())
        .await?;
        Ok(())
    }

    /// Ended records (not `running`) that have samples but no stored series: those that ended
    /// before series were stored, or whose series could not be stored when they ended.
    pub async fn sessions_without_envelope(&self) -> Result<Vec<i64>, Error> {
        sqlx::query_scalar(
            "SELECT s.id FROM sessions s WHERE s.status <> 'running' \
             AND EXISTS (SELECT 1 FROM sample_chunks c WHERE c.session_id = s.id) \
             AND NOT EXISTS (SELECT 1 FROM session_envelopes e WHERE e.session_id = s.id) \
             ORDER BY s.id",
        )
        .fetch_all(self.pool())
        .await
    }

    /// Remove the raw samples of ended records that started before `before` (RFC 3339 UTC) and
    /// have a stored series; their metrics, outcomes and series stay. Returns (records,
    /// samples) removed.
    pub async fn remove_raw_samples(&self, before: &str, now: &str) -> Result<(i64, i64), Error> {
        let ids: Vec<(i64, i64)> = sqlx::query_as(
            "SELECT s.id, e.samples FROM sessions s \
             JOIN session_envelopes e ON e.session_id = s.id \
             WHERE s.status <> 'running' AND s.started_at IS NOT NULL AND s.started_at < $1 \
             AND e.raw_removed_at IS NULL ORDER BY s.id",
        )
        .bind(before)
        .fetch_all(self.pool())
        .await?;
        let (mut records, mut samples) = (0, 0);
        for (id, n) in ids {
            let mut tx = self.pool().begin().await?;
            sqlx::query("DELETE FROM sample_chunks WHERE session_id = $1")
                .bind(id)
                .execute(&mut *tx)
                .await?;
            sqlx::query("UPDATE session_envelopes SET raw_removed_at = $1 WHERE session_id = $2")
                .bind(now)
                .bind(id)
                .execute(&mut *tx)
                .await?;
            tx.commit().await?;
            records += 1;
            samples += n;
        }
        Ok((records, samples))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_series_decodes_to_what_was_encoded_bit_for_bit() {
        let mut d = Decimator::with_per(PER, CHANNELS);
        for k in 0..(3 * PER + 17) {
            let t = k as f64 * 1e-3;
            d.push(
                t,
                (0..CHANNELS).map(|c| (t * (c + 1) as f64).sin() * 40.0 + c as f64),
            );
        }
        let d = d.finish();
        assert_eq!(d.columns(), 4);
        let data = encode(&d);
        let back = decode(PER, d.columns(), &data).unwrap();
        assert_eq!(back.per_column(), PER);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.t_s), bits(&d.t_s));
        assert_eq!(back.channels.len(), CHANNELS);
        for (a, b) in back.channels.iter().zip(&d.channels) {
            assert_eq!(bits(a), bits(b));
        }
        // A blob of the wrong size or not zstd is an error, not a short series.
        assert!(decode(PER, d.columns() + 1, &data).is_err());
        assert!(decode(PER, d.columns(), b"not zstd").is_err());
    }
}
