//! A session's samples decimated for plotting: each channel's minimum and maximum per pixel
//! column, in the order they occurred, so a line through them draws every excursion of the full
//! series (as the dashboard's CSV worker did in the browser, from the whole CSV).

/// Min/max per column of `per` consecutive samples, for `t` and each channel.
pub struct Decimator {
    per: usize,
    in_bucket: usize,
    first_t: f64,
    last_t: f64,
    /// (min, index of min, max, index of max) per channel in the current column.
    acc: Vec<(f64, usize, f64, usize)>,
    /// Per column: the first and last time.
    pub t_s: Vec<f64>,
    /// Per channel, per column: its min and max, the earlier first.
    pub channels: Vec<Vec<f64>>,
}

impl Decimator {
    /// For `total` samples of `n` channels drawn as at most `columns` columns.
    pub fn new(total: usize, columns: usize, n: usize) -> Self {
        let per = total.div_ceil(columns.max(1)).max(1);
        let cols = total.div_ceil(per);
        Decimator {
            per,
            in_bucket: 0,
            first_t: 0.0,
            last_t: 0.0,
            acc: vec![(f64::INFINITY, 0, f64::NEG_INFINITY, 0); n],
            t_s: Vec::with_capacity(2 * cols),
            channels: (0..n).map(|_| Vec::with_capacity(2 * cols)).collect(),
        }
    }

    /// Columns of exactly `per` samples each (the last may be partial), `n` channels.
    pub fn with_per(per: usize, n: usize) -> Self {
        Decimator {
            per: per.max(1),
            in_bucket: 0,
            first_t: 0.0,
            last_t: 0.0,
            acc: vec![(f64::INFINITY, 0, f64::NEG_INFINITY, 0); n],
            t_s: Vec::new(),
            channels: (0..n).map(|_| Vec::new()).collect(),
        }
    }

    /// A finished decimation's columns: `per` samples each, times and channels as
    /// [`Decimator::finish`] leaves them (what [`crate::store::envelope`] stores).
    pub fn from_columns(per: usize, t_s: Vec<f64>, channels: Vec<Vec<f64>>) -> Self {
        Decimator {
            per: per.max(1),
            in_bucket: 0,
            first_t: 0.0,
            last_t: 0.0,
            acc: Vec::new(),
            t_s,
            channels,
        }
    }

    /// Columns made.
    pub fn columns(&self) -> usize {
        self.t_s.len() / 2
    }

    /// The same series at `factor` times fewer samples per column: each `factor` consecutive
    /// columns become one, with the minimum and maximum of them in the order they came. For
    /// finite values this is exactly what decimating the samples at `factor · per` gives (the
    /// first of equal extremes is the one kept either way; a test holds the two equal).
    pub fn coarsen(&self, factor: usize) -> Decimator {
        let factor = factor.max(1);
        let groups = self.columns().div_ceil(factor);
        let mut t_s = Vec::with_capacity(2 * groups);
        for g in self.t_s.chunks(2 * factor) {
            t_s.extend([g[0], g[g.len() - 1]]);
        }
        let channels = self
            .channels
            .iter()
            .map(|c| {
                let mut out = Vec::with_capacity(2 * groups);
                for g in c.chunks(2 * factor) {
                    // (value, column) of the first minimum and the first maximum; within a
                    // column the pair is in time order.
                    let (mut lo, mut lo_col, mut lo_first) = (f64::INFINITY, usize::MAX, true);
                    let (mut hi, mut hi_col) = (f64::NEG_INFINITY, usize::MAX);
                    for (i, p) in g.chunks(2).enumerate() {
                        let (a, b) = (p[0], p[1]);
                        let (min, max) = (a.min(b), a.max(b));
                        if min < lo || lo_col == usize::MAX {
                            (lo, lo_col, lo_first) = (min, i, a <= b);
                        }
                        if max > hi || hi_col == usize::MAX {
                            (hi, hi_col) = (max, i);
                        }
                    }
                    let min_first = lo_col < hi_col || (lo_col == hi_col && lo_first);
                    out.extend(if min_first { [lo, hi] } else { [hi, lo] });
                }
                out
            })
            .collect();
        Decimator::from_columns(self.per * factor, t_s, channels)
    }

    /// Samples per column.
    pub fn per_column(&self) -> usize {
        self.per
    }

    /// One sample: its time and its channels' values.
    pub fn push(&mut self, t_s: f64, values: impl IntoIterator<Item = f64>) {
        if self.in_bucket == 0 {
            self.first_t = t_s;
            self.acc.fill((f64::INFINITY, 0, f64::NEG_INFINITY, 0));
        }
        self.last_t = t_s;
        let i = self.in_bucket;
        for (a, v) in self.acc.iter_mut().zip(values) {
            if v < a.0 {
                (a.0, a.1) = (v, i);
            }
            if v > a.2 {
                (a.2, a.3) = (v, i);
            }
        }
        self.in_bucket += 1;
        if self.in_bucket == self.per {
            self.flush();
        }
    }

    fn flush(&mut self) {
        if self.in_bucket == 0 {
            return;
        }
        self.t_s.extend([self.first_t, self.last_t]);
        for (out, &(lo, lo_at, hi, hi_at)) in self.channels.iter_mut().zip(&self.acc) {
            out.extend(if lo_at <= hi_at { [lo, hi] } else { [hi, lo] });
        }
        self.in_bucket = 0;
    }

    /// Close the last, partial column.
    pub fn finish(mut self) -> Self {
        self.flush();
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_column_keeps_its_extremes_in_the_order_they_came() {
        // 10 samples, 3 columns: 4 + 4 + 2.
        let mut d = Decimator::new(10, 3, 2);
        assert_eq!(d.per_column(), 4);
        let ramp = [5.0, 1.0, 9.0, 3.0, 0.0, 8.0, 2.0, 2.0, 7.0, -1.0];
        for (k, &v) in ramp.iter().enumerate() {
            d.push(k as f64, [v, -v]);
        }
        let d = d.finish();
        assert_eq!(d.t_s, vec![0.0, 3.0, 4.0, 7.0, 8.0, 9.0]);
        // Column 1: min 1 (2nd) before max 9 (3rd); column 2: min 0 before max 8; column 3:
        // max 7 before min -1.
        assert_eq!(d.channels[0], vec![1.0, 9.0, 0.0, 8.0, 7.0, -1.0]);
        assert_eq!(d.channels[1], vec![-1.0, -9.0, 0.0, -8.0, -7.0, 1.0]);
    }

    use proptest::prelude::*;

    proptest! {
        /// Coarsening stored columns is decimating the samples at the coarser width, so the
        /// stored series (issue 15) answers exactly what the raw samples would.
        #[test]
        fn coarsening_columns_is_decimating_the_samples_coarser(
            values in proptest::collection::vec(
                    prop_oneof![(-3i8..3).prop_map(f64::from), -1e3f64..1e3], 1..400),
            per in 1usize..9,
            factor in 1usize..7,
        ) {
            let mut fine = Decimator::with_per(per, 2);
            let mut coarse = Decimator::with_per(per * factor, 2);
            for (k, &v) in values.iter().enumerate() {
                fine.push(k as f64, [v, -v]);
                coarse.push(k as f64, [v, -v]);
            }
            let (fine, coarse) = (fine.finish(), coarse.finish());
            let c = fine.coarsen(factor);
            prop_assert_eq!(c.per_column(), coarse.per_column());
            prop_assert_eq!(&c.t_s, &coarse.t_s);
            prop_assert_eq!(&c.channels, &coarse.channels);
        }
    }

    #[test]
    fn fewer_samples_than_columns_keep_every_sample() {
        let mut d = Decimator::new(3, 1000, 1);
        for k in 0..3 {
            d.push(k as f64, [k as f64]);
        }
        let d = d.finish();
        assert_eq!(d.per_column(), 1);
        assert_eq!(d.channels[0], vec![0.0, 0.0, 1.0, 1.0, 2.0, 2.0]);
    }
}
