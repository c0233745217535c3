//! Upload throughput: stages 1 GiB, sent as 1 MiB chunks from memory, into a store under the
//! target directory, and prints MB/s (1 MB = 10⁶ bytes) including the final fsync. Each run
//! starts from a clean page cache for the file (a new file), so the fsync writes the whole GiB
//! to the disk. Two bounds are printed after it: SHA-256 alone, and a plain write + fsync.
//! Run with `cargo bench --bench upload`.
//!
//! On a 2-core VM the first GiB a process writes is slow in the page-cache copy itself (a plain
//! `write` + fsync: ~0.3 GB/s, then 0.55–1.6 GB/s), so read run 0 against that, and the median.

use std::io::Write;
use std::time::Instant;

use bytes::Bytes;
use futures_util::stream;
use sha2::{Digest, Sha256};
use tidal_torque::service::store::Store;

const CHUNK_BYTES: usize = 1 << 20;
const CHUNKS: usize = 1024;
const RUNS: usize = 5;

fn main() {
    // `cargo bench` passes `--bench`; a test run (`cargo test --benches`) does one small run.
    let quick = !std::env::args().any(|a| a == "--bench");
    let (chunks, runs) = if quick { (16, 1) } else { (CHUNKS, RUNS) };
    let root = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("upload-bench");
    let store = Store::open(&root).expect("store");
    let chunk = Bytes::from(
        (0..CHUNK_BYTES)
            .map(|i| (i * 31 + i / 977) as u8)
            .collect::<Vec<u8>>(),
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .build()
        .expect("runtime");
    let bytes = (chunks * CHUNK_BYTES) as f64;
    let mut rates = Vec::new();
    for run in 0..runs {
        let body = stream::iter((0..chunks).map(|_| Ok::<_, String>(chunk.clone())));
        let start = Instant::now();
        let staged = rt.block_on(store.stage(body, u64::MAX)).expect("stage");
        let secs = start.elapsed().as_secs_f64();
        let commit_start = Instant::now();
        let object = store.commit(staged).expect("commit");
        let commit_ms = commit_start.elapsed().as_secs_f64() * 1e3;
        let rate = bytes / secs / 1e6;
        println!(
            "upload/stage run {run}: {} MiB in {secs:.3} s = {rate:.0} MB/s ({:.0} MiB/s), commit {commit_ms:.1} ms",
            (chunks * CHUNK_BYTES) >> 20,
            bytes / secs / (1u64 << 20) as f64,
        );
        store.remove(&object.sha256).expect("remove");
        rates.push(rate);
    }
    rates.sort_by(f64::total_cmp);
    println!("upload/stage median: {:.0} MB/s", rates[rates.len() / 2]);

    // The two bounds: SHA-256 alone, and writing plus fsync alone (the disk).
    let start = Instant::now();
    let mut hasher = Sha256::new();
    for _ in 0..chunks {
        hasher.update(&chunk);
    }
    std::hint::black_box(hasher.finalize());
    println!(
        "bound/sha256 from memory: {:.0} MB/s",
        bytes / start.elapsed().as_secs_f64() / 1e6
    );
    let path = root.join("write-bound.bin");
    for run in 0..runs {
        let start = Instant::now();
        let mut f = std::fs::File::create(&path).expect("create");
        for _ in 0..chunks {
            f.write_all(&chunk).expect("write");
        }
        f.sync_all().expect("fsync");
        println!(
            "bound/write+fsync run {run}: {:.0} MB/s",
            bytes / start.elapsed().as_secs_f64() / 1e6
        );
        std::fs::remove_file(&path).expect("remove");
    }
}
