//! The stored samples (issue 15): bytes per session-second in the compact encoding against
//! format 1, on simulated sessions, and the time to read a 30-minute session back (every
//! sample), to make its stored decimated series and to serve the report's plot (1200 min/max
//! columns) from that, on an SQLite file. `cargo bench -p carpal-server --bench samples`; the storage figures are printed
//! first (they are not timings, so they do not vary from run to run).

use carpal_control::controllers::ControllerKind;
use carpal_control::trajectory::Trajectory;
use carpal_server::rt::control::{Sample, record_simulated};
use carpal_server::store::samples::{CHUNK, FIELDS, Packed};
use carpal_server::store::{Store, compact, envelope};
use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;

const LONG_S: f64 = 1800.0;

fn session(kind: ControllerKind, t: Trajectory, seconds: f64) -> Vec<Sample> {
    record_simulated(kind, t, seconds, 1).expect("a simulated session")
}

fn per_second(samples: &[Sample]) -> f64 {
    let bytes: usize = samples
        .chunks(CHUNK)
        .map(|c| compact::encode(c).len())
        .sum();
    bytes as f64 / (samples.len() as f64 / 1000.0)
}

/// A session stored in a fresh SQLite file; its id, and the file's size per session-second.
async fn stored(store: &Store, dir: &std::path::Path, samples: &[Sample]) -> (i64, f64) {
    let id = store.bench_session().await.expect("a session row");
    for (seq, c) in samples.chunks(CHUNK).enumerate() {
        store
            .insert_chunk(id, seq as i64, &Packed::new(c))
            .await
            .expect("stored");
    }
    store.checkpoint().await.expect("checkpoint");
    let size = std::fs::metadata(dir.join("bench.db")).map_or(0, |m| m.len());
    (id, size as f64 / (samples.len() as f64 / 1000.0))
}

fn benches(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    println!(
        "stored bytes per session-second (format 1: {} B)",
        FIELDS * 8 * 1000
    );
    for (name, kind, t) in [
        (
            "dlfnn-ntsmc, group 1",
            ControllerKind::DlfnnNtsmc,
            Trajectory::Group1,
        ),
        (
            "dlfnn-ntsmc, group 2",
            ControllerKind::DlfnnNtsmc,
            Trajectory::Group2,
        ),
        (
            "dlfnn-ntsmc, group 3",
            ControllerKind::DlfnnNtsmc,
            Trajectory::Group3,
        ),
        ("pid, group 1", ControllerKind::Pid, Trajectory::Group1),
    ] {
        println!(
            "  {name}, 120 s: {:.0} B",
            per_second(&session(kind, t, 120.0))
        );
    }
    let long = session(ControllerKind::DlfnnNtsmc, Trajectory::Group2, LONG_S);
    let dir = tempfile::tempdir().unwrap();
    let store = rt
        .block_on(Store::open(&dir.path().join("bench.db")))
        .unwrap();
    let (id, file) = rt.block_on(stored(&store, dir.path(), &long));
    println!(
        "  dlfnn-ntsmc, group 2, {LONG_S} s: {:.0} B encoded, {file:.0} B of SQLite file",
        per_second(&long)
    );

    let chunk = &long[60_000..61_000];
    let packed = compact::encode(chunk);
    c.bench_function("encode one chunk (1000 samples)", |b| {
        b.iter(|| compact::encode(black_box(chunk)))
    });
    c.bench_function("decode one chunk (1000 samples)", |b| {
        b.iter(|| compact::decode(60_000, 1000, black_box(&packed)).unwrap())
    });
    let mut g = c.benchmark_group("30-minute session");
    g.sample_size(10);
    g.bench_function("read back every sample", |b| {
        b.iter(|| {
            rt.block_on(async {
                let mut n = 0;
                let mut seq = 0;
                loop {
                    let chunks = store.chunks(id, seq, 32).await.unwrap();
                    let Some(last) = chunks.last() else { break };
                    seq = last.seq + 1;
                    for c in &chunks {
                        n += c.samples().unwrap().len();
                    }
                }
                assert_eq!(n, long.len());
            })
        })
    });
    // The report's plot of 1200 columns, as GET /sessions/{id}/samples/decimated serves it for
    // an ended session: the stored series, coarsened (2 columns of it per column here).
    rt.block_on(async {
        let (n, series) = store.decimate_raw(id, envelope::PER).await.unwrap();
        store.put_envelope(id, n, &series).await.unwrap();
        println!(
            "  its stored decimated series: {} B ({:.0} B per session-second)",
            envelope::encode(&series).len(),
            envelope::encode(&series).len() as f64 / LONG_S
        );
    });
    let per = envelope::per_column(long.len() as i64, 1200);
    g.bench_function(
        "decimated series, 1200 columns, from the stored series",
        |b| {
            b.iter(|| {
                rt.block_on(async {
                    let e = store.envelope(id).await.unwrap().unwrap();
                    black_box(e.series.coarsen(per / envelope::PER))
                })
            })
        },
    );
    // What the end of a session adds to make that series (every sample decoded once).
    g.bench_function("making the stored series from the raw samples", |b| {
        b.iter(|| {
            rt.block_on(async { black_box(store.decimate_raw(id, envelope::PER).await.unwrap()) })
        })
    });
    g.finish();
}

criterion_group!(samples, benches);
criterion_main!(samples);
