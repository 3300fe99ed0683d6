//! Criterion benches of the Rust MMR core, with `Throughput::Bytes` = bytes of the f32 memory,
//! so criterion reports GiB/s against the memory size (one pass = reading it once).
//!
//! `cargo bench --bench mmr` (set `S2P_BENCH_N` to change the number of rows, default 200k).

use _core::{mmr, DType, MemoryIndex, Metric};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;

/// Clustered unit vectors: `n` rows around `clusters` random centres.
fn clustered(n: usize, dim: usize, clusters: usize, seed: u64) -> Vec<f32> {
    let mut state = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        // Sum of 4 uniforms: a cheap, roughly Gaussian draw.
        let mut s = 0f32;
        for sh in [0, 16, 32, 48] {
            s += ((state >> sh) & 0xFFFF) as f32 / 65535.0 - 0.5;
        }
        s
    };
    let centres: Vec<f32> = (0..clusters * dim).map(|_| next()).collect();
    let mut out = vec![0f32; n * dim];
    for (i, row) in out.chunks_mut(dim).enumerate() {
        let c = &centres[(i % clusters) * dim..(i % clusters + 1) * dim];
        for (x, cx) in row.iter_mut().zip(c) {
            *x = cx + 0.5 * next();
        }
        let norm = row.iter().map(|x| x * x).sum::<f32>().sqrt();
        row.iter_mut().for_each(|x| *x /= norm);
    }
    out
}

fn bench_mmr(c: &mut Criterion) {
    let n: usize = std::env::var("S2P_BENCH_N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(200_000);
    let dim = 768;
    let data = clustered(n, dim, 100, 7);
    let query: Vec<f32> = data[5 * dim..6 * dim].iter().map(|x| x + 0.01).collect();
    let bytes = (n * dim * 4) as u64;

    let mut g = c.benchmark_group(format!("mmr_n{n}_d{dim}"));
    g.throughput(Throughput::Bytes(bytes));
    g.sample_size(10);
    g.bench_function("floor_matvec", |b| {
        b.iter(|| {
            use rayon::prelude::*;
            let v: Vec<f32> = data
                .par_chunks(dim)
                .map(|r| _core::kernels::dot(r, &query))
                .collect();
            black_box(v)
        })
    });
    for k in [10usize, 50] {
        g.bench_with_input(BenchmarkId::new("mmr_fn", k), &k, |b, &k| {
            b.iter(|| black_box(mmr(&data, n, dim, &query, k, 0.5, None, Metric::Cosine).unwrap()))
        });
    }
    for (name, dtype) in [("index_f32", DType::F32), ("index_f16", DType::F16)] {
        let idx = MemoryIndex::new(&data, n, dim, Metric::Cosine, dtype).unwrap();
        for k in [10usize, 50] {
            g.bench_with_input(BenchmarkId::new(name, k), &k, |b, &k| {
                b.iter(|| black_box(idx.mmr(&query, k, 0.5, None).unwrap()))
            });
        }
    }
    g.finish();
}

criterion_group!(benches, bench_mmr);
criterion_main!(benches);
