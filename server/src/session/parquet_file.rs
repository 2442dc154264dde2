//! A session's samples as Apache Parquet (issue 15), for researchers who read them with pandas
//! or polars: one row per sample, the CSV's columns (`k` as INT64, the rest DOUBLE, the same
//! values), zstd-compressed, a row group per [`ROWS_PER_GROUP`] samples, and the CSV's comment
//! line (patient, start, what ran, controller, units) as the file's `carpal` key-value metadata.
//! Written as it goes to any [`Write`]: the server streams it ([`ChannelWrite`]).

use crate::rt::control::Sample;
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::data_type::{DoubleType, Int64Type};
use parquet::errors::ParquetError;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use parquet::file::writer::SerializedFileWriter;
use parquet::schema::types::Type;
use std::io::Write;
use std::sync::Arc;

/// Samples per row group: 50 s at 1 kHz, about 2.4 MB of values before compression.
pub const ROWS_PER_GROUP: usize = 50_000;

/// The column names, as the CSV's header: `k`, `t_s`, then `theta_d_deg_FE`, ….
pub fn column_names() -> Vec<String> {
    let mut names = vec!["k".to_owned(), "t_s".to_owned()];
    for field in Sample::COLUMNS {
        for j in ["FE", "AA", "PS"] {
            names.push(format!("{field}_{j}"));
        }
    }
    names
}

/// A Parquet file of samples being written.
pub struct SamplesParquet<W: Write + Send> {
    file: SerializedFileWriter<W>,
    /// Samples of the row group not yet written.
    pending: Vec<Sample>,
}

impl<W: Write + Send> SamplesParquet<W> {
    /// A file whose `carpal` metadata says `about`.
    pub fn new(out: W, about: &str) -> Result<Self, ParquetError> {
        let mut fields = vec![Arc::new(
            Type::primitive_type_builder("k", parquet::basic::Type::INT64)
                .with_repetition(parquet::basic::Repetition::REQUIRED)
                .build()?,
        )];
        for name in &column_names()[1..] {
            fields.push(Arc::new(
                Type::primitive_type_builder(name, parquet::basic::Type::DOUBLE)
                    .with_repetition(parquet::basic::Repetition::REQUIRED)
                    .build()?,
            ));
        }
        let schema = Type::group_type_builder("samples")
            .with_fields(fields)
            .build()?;
        let props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(3)?))
            // Floats as byte planes (their high bytes repeat from row to row) and no
            // dictionary: 30 % smaller than plain encoding under the same zstd (266 against
            // 376 kB for a 4-second session, tests/parquet).
            .set_dictionary_enabled(false)
            .set_encoding(Encoding::BYTE_STREAM_SPLIT)
            .set_column_encoding("k".into(), Encoding::DELTA_BINARY_PACKED)
            .set_created_by(format!("carpal {}", env!("CARGO_PKG_VERSION")))
            .set_key_value_metadata(Some(vec![KeyValue::new(
                "carpal".to_owned(),
                about.to_owned(),
            )]))
            .build();
        Ok(SamplesParquet {
            file: SerializedFileWriter::new(out, Arc::new(schema), Arc::new(props))?,
            pending: Vec::with_capacity(ROWS_PER_GROUP),
        })
    }

    /// Add samples, in order; full row groups are written.
    pub fn push(&mut self, samples: &[Sample]) -> Result<(), ParquetError> {
        for s in samples {
            self.pending.push(*s);
            if self.pending.len() == ROWS_PER_GROUP {
                self.write_group()?;
            }
        }
        Ok(())
    }

    fn write_group(&mut self) -> Result<(), ParquetError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let mut group = self.file.next_row_group()?;
        let mut column = 0;
        while let Some(mut c) = group.next_column()? {
            if column == 0 {
                let k: Vec<i64> = self.pending.iter().map(|s| s.k as i64).collect();
                c.typed::<Int64Type>().write_batch(&k, None, None)?;
            } else {
                let v: Vec<f64> = self.pending.iter().map(|s| s.channel(column - 1)).collect();
                c.typed::<DoubleType>().write_batch(&v, None, None)?;
            }
            c.close()?;
            column += 1;
        }
        group.close()?;
        self.pending.clear();
        Ok(())
    }

    /// Write the last row group and the footer; the writer back.
    pub fn finish(mut self) -> Result<W, ParquetError> {
        self.write_group()?;
        self.file.into_inner()
    }
}

/// A [`Write`] that sends what is written, in pieces of about 256 KiB, to an async receiver
/// (an HTTP body), from a blocking thread. Fails once the receiver is gone (the client left).
pub struct ChannelWrite {
    tx: tokio::sync::mpsc::Sender<std::io::Result<Vec<u8>>>,
    buf: Vec<u8>,
}

const PIECE: usize = 256 * 1024;

impl ChannelWrite {
    /// A writer to `tx`.
    pub fn new(tx: tokio::sync::mpsc::Sender<std::io::Result<Vec<u8>>>) -> Self {
        ChannelWrite {
            tx,
            buf: Vec::with_capacity(PIECE),
        }
    }

    fn send(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let piece = std::mem::replace(&mut self.buf, Vec::with_capacity(PIECE));
        self.tx
            .blocking_send(Ok(piece))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "client gone"))
    }
}

impl Write for ChannelWrite {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        if self.buf.len() >= PIECE {
            self.send()?;
        }
        Ok(b.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.send()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parquet::file::reader::{FileReader, SerializedFileReader};
    use parquet::record::Field;

    #[test]
    fn the_file_reads_back_as_the_samples_it_was_written_from() {
        let samples: Vec<Sample> = (0..(ROWS_PER_GROUP + 1234) as u64)
            .map(|k| Sample::from_channels(k, |c| (k as f64 * 1e-3 * (c + 1) as f64).sin()))
            .collect();
        let mut w = SamplesParquet::new(Vec::new(), "a test").unwrap();
        w.push(&samples[..10]).unwrap();
        w.push(&samples[10..]).unwrap();
        let mut file = tempfile::tempfile().unwrap();
        file.write_all(&w.finish().unwrap()).unwrap();
        let r = SerializedFileReader::new(file).unwrap();
        let meta = r.metadata().file_metadata();
        assert_eq!(meta.num_rows(), samples.len() as i64);
        assert_eq!(r.metadata().num_row_groups(), 2);
        let kv = meta.key_value_metadata().unwrap();
        assert_eq!(kv[0].key, "carpal");
        assert_eq!(kv[0].value.as_deref(), Some("a test"));
        let names: Vec<String> = meta
            .schema_descr()
            .columns()
            .iter()
            .map(|c| c.name().to_owned())
            .collect();
        assert_eq!(names, column_names());
        for (row, s) in r.get_row_iter(None).unwrap().zip(&samples) {
            let row = row.unwrap();
            let values: Vec<&Field> = row.get_column_iter().map(|(_, f)| f).collect();
            assert_eq!(values[0], &Field::Long(s.k as i64));
            for c in 0..values.len() - 1 {
                assert_eq!(values[c + 1], &Field::Double(s.channel(c)), "column {c}");
            }
        }
    }
}
