//! The Rust core against a plain f64 textbook MMR, and its refusals of bad input.

use _core::{mmr, mmr_with_stats, CoreError, DType, MemoryIndex, Metric};

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0
    }
}

fn clustered(n: usize, dim: usize, clusters: usize, spread: f32, seed: u64) -> Vec<f32> {
    let mut r = Rng(seed | 1);
    let centres: Vec<f32> = (0..clusters * dim).map(|_| r.next()).collect();
    (0..n)
        .flat_map(|i| {
            let c = i % clusters;
            (0..dim)
                .map(|j| centres[c * dim + j] + spread * r.next())
                .collect::<Vec<_>>()
        })
        .collect()
}

/// Textbook greedy MMR in f64: O(k * n * |C|), obviously right.
fn reference(
    e: &[f32],
    dim: usize,
    q: &[f32],
    k: usize,
    lambda: f64,
    cands: &[usize],
    cosine: bool,
) -> Vec<(usize, f64)> {
    let norm = |v: &[f32]| v.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt();
    let row = |i: usize| &e[i * dim..(i + 1) * dim];
    let sim = |a: &[f32], b: &[f32]| {
        let d: f64 = a.iter().zip(b).map(|(&x, &y)| x as f64 * y as f64).sum();
        if cosine {
            d / (norm(a) * norm(b))
        } else {
            d
        }
    };
    let mut chosen: Vec<usize> = Vec::new();
    let mut out = Vec::new();
    while out.len() < k.min(cands.len()) {
        let mut best: Option<(usize, f64)> = None;
        for &i in cands {
            if chosen.contains(&i) {
                continue;
            }
            let red = chosen
                .iter()
                .map(|&j| sim(row(i), row(j)))
                .fold(None, |m: Option<f64>, s| Some(m.map_or(s, |m| m.max(s))))
                .unwrap_or(0.0);
            let s = lambda * sim(row(i), q) - (1.0 - lambda) * red;
            if best.is_none_or(|(bi, bs)| s > bs || (s == bs && i < bi)) {
                best = Some((i, s));
            }
        }
        let (i, s) = best.unwrap();
        chosen.push(i);
        out.push((i, s));
    }
    out
}

/// Same picks, or a difference explained by a near-tie (score gap below `tol`).
fn assert_matches(got: &[i64], got_scores: &[f32], want: &[(usize, f64)], tol: f64, ctx: &str) {
    assert_eq!(got.len(), want.len(), "{ctx}: length");
    for (t, ((&g, &gs), &(w, ws))) in got.iter().zip(got_scores).zip(want).enumerate() {
        if g as usize != w {
            assert!(
                (gs as f64 - ws).abs() < tol,
                "{ctx}: step {t} picked {g} ({gs}) but reference picked {w} ({ws})"
            );
            return; // after a near-tie the sequences may legitimately diverge
        }
        assert!(
            (gs as f64 - ws).abs() < 1e-4,
            "{ctx}: step {t} score {gs} vs {ws}"
        );
    }
}

#[test]
fn mmr_and_index_match_reference() {
    for (seed, (n, dim, clusters, spread)) in [
        (200, 16, 5, 0.1),
        (300, 8, 3, 0.02),
        (150, 32, 150, 0.5),
        (64, 4, 2, 0.0),
    ]
    .into_iter()
    .enumerate()
    {
        let e = clustered(n, dim, clusters, spread, 11 + seed as u64);
        let q: Vec<f32> = clustered(1, dim, 1, 0.3, 99 + seed as u64);
        let all: Vec<usize> = (0..n).collect();
        let subset: Vec<usize> = (0..n).filter(|i| i % 3 != 1).rev().collect();
        let subset_i64: Vec<i64> = subset.iter().map(|&i| i as i64).collect();
        let f32_idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
        let dot_idx = MemoryIndex::new(&e, n, dim, Metric::Dot, DType::F32).unwrap();
        for lambda in [0.0f32, 0.3, 0.5, 1.0] {
            for k in [1usize, 5, n, n + 3] {
                let ctx = format!("case {seed} lambda {lambda} k {k}");
                let want = reference(&e, dim, &q, k, lambda as f64, &all, true);
                let got = mmr(&e, n, dim, &q, k, lambda, None, Metric::Cosine).unwrap();
                assert_matches(&got.indices, &got.scores, &want, 1e-5, &ctx);
                let got = f32_idx.mmr(&q, k, lambda, None).unwrap();
                assert_matches(
                    &got.indices,
                    &got.scores,
                    &want,
                    1e-5,
                    &format!("{ctx} index"),
                );

                let want = reference(&e, dim, &q, k, lambda as f64, &all, false);
                let got = mmr(&e, n, dim, &q, k, lambda, None, Metric::Dot).unwrap();
                assert_matches(
                    &got.indices,
                    &got.scores,
                    &want,
                    1e-4,
                    &format!("{ctx} dot"),
                );
                let got = dot_idx.mmr(&q, k, lambda, None).unwrap();
                assert_matches(
                    &got.indices,
                    &got.scores,
                    &want,
                    1e-4,
                    &format!("{ctx} dot idx"),
                );

                let want = reference(&e, dim, &q, k, lambda as f64, &subset, true);
                let got =
                    mmr(&e, n, dim, &q, k, lambda, Some(&subset_i64), Metric::Cosine).unwrap();
                assert_matches(
                    &got.indices,
                    &got.scores,
                    &want,
                    1e-5,
                    &format!("{ctx} subset"),
                );
                let got = f32_idx.mmr(&q, k, lambda, Some(&subset_i64)).unwrap();
                assert_matches(
                    &got.indices,
                    &got.scores,
                    &want,
                    1e-5,
                    &format!("{ctx} sub idx"),
                );
            }
        }
    }
}

#[test]
fn f16_index_is_exact_for_its_stored_rows() {
    let (n, dim) = (500, 24);
    let e = clustered(n, dim, 7, 0.2, 5);
    let q = clustered(1, dim, 1, 0.2, 6);
    let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F16).unwrap();
    // The reference runs on what the index stores: the normalised rows rounded to f16.
    let stored: Vec<f32> = (0..n).flat_map(|g| idx.row(g)).collect();
    let all: Vec<usize> = (0..n).collect();
    for lambda in [0.1f32, 0.5, 0.9] {
        let got = idx.mmr(&q, 10, lambda, None).unwrap();
        // The f16 rows are not exactly unit length: the reference uses raw dots on them.
        let qn: Vec<f32> = {
            let s = q.iter().map(|x| x * x).sum::<f32>().sqrt();
            q.iter().map(|x| x / s).collect()
        };
        let want = reference(&stored, dim, &qn, 10, lambda as f64, &all, false);
        assert_matches(
            &got.indices,
            &got.scores,
            &want,
            1e-5,
            &format!("f16 {lambda}"),
        );
    }
}

#[test]
fn lambda_one_is_stable_top_k() {
    // Many exact duplicates: ties must go to the lowest index.
    let base = clustered(10, 8, 10, 0.0, 3);
    let e: Vec<f32> = (0..10).flat_map(|_| base.clone()).collect();
    let n = 100;
    let q = base[16..24].to_vec(); // row 2's vector
    let got = mmr(&e, n, 8, &q, 5, 1.0, None, Metric::Cosine).unwrap();
    assert_eq!(got.indices, vec![2, 12, 22, 32, 42]);
    let idx = MemoryIndex::new(&e, n, 8, Metric::Cosine, DType::F32).unwrap();
    assert_eq!(
        idx.search(&q, 5, None).unwrap().indices,
        vec![2, 12, 22, 32, 42]
    );
}

#[test]
fn lazy_evaluation_touches_few_rows() {
    let (n, dim) = (20_000, 64);
    let e = clustered(n, dim, 50, 0.3, 21);
    let q = clustered(1, dim, 1, 0.3, 22);
    let (_, stats) = mmr_with_stats(&e, n, dim, &q, 10, 0.5, None, Metric::Cosine).unwrap();
    // Exactly one full refresh (the pass after the first pick), then lazy steps. (A row whose
    // catch-up stops short below the frontier is counted again when it is read again.)
    assert_eq!(stats.full_passes, 1, "{stats:?}");
    assert!(stats.lazy_evals < n / 3, "{stats:?}");
    let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
    let (_, stats) = idx.mmr_with_stats(&q, 10, 0.5, None).unwrap();
    assert_eq!(stats.full_passes, 0, "{stats:?}");
    assert!(stats.lazy_evals < n / 3, "{stats:?}");
}

#[test]
fn batch_equals_single_queries() {
    let (n, dim) = (2000, 32);
    let e = clustered(n, dim, 9, 0.3, 31);
    let qs = clustered(6, dim, 3, 0.3, 32);
    let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
    let batch = idx.mmr_batch(&qs, 6, 7, 0.4).unwrap();
    for (i, sel) in batch.iter().enumerate() {
        let single = idx.mmr(&qs[i * dim..(i + 1) * dim], 7, 0.4, None).unwrap();
        assert_eq!(sel, &single);
    }
}

fn arg_of(r: Result<impl std::fmt::Debug, CoreError>) -> &'static str {
    r.expect_err("must be refused").arg()
}

#[test]
fn bad_input_names_the_argument() {
    let e = clustered(10, 4, 2, 0.1, 1);
    let q = vec![1.0f32, 0.0, 0.0, 0.0];
    let c = Metric::Cosine;
    assert_eq!(arg_of(mmr(&e, 10, 4, &q, 0, 0.5, None, c)), "k");
    assert_eq!(arg_of(mmr(&e, 10, 4, &q, 3, 1.5, None, c)), "lambda_");
    assert_eq!(arg_of(mmr(&e, 10, 4, &q, 3, f32::NAN, None, c)), "lambda_");
    assert_eq!(arg_of(mmr(&e, 10, 4, &q[..3], 3, 0.5, None, c)), "query");
    assert_eq!(arg_of(mmr(&e, 10, 4, &[0.0; 4], 3, 0.5, None, c)), "query");
    assert_eq!(
        arg_of(mmr(&e, 10, 4, &[f32::NAN; 4], 3, 0.5, None, c)),
        "query"
    );
    assert_eq!(arg_of(mmr(&[], 0, 4, &q, 3, 0.5, None, c)), "embeddings");
    assert_eq!(
        arg_of(mmr(&e, 10, 4, &q, 3, 0.5, Some(&[1, 10]), c)),
        "candidates"
    );
    assert_eq!(
        arg_of(mmr(&e, 10, 4, &q, 3, 0.5, Some(&[-1]), c)),
        "candidates"
    );
    assert_eq!(
        arg_of(mmr(&e, 10, 4, &q, 3, 0.5, Some(&[2, 2]), c)),
        "candidates"
    );
    let mut bad = e.clone();
    bad[9] = f32::INFINITY;
    assert_eq!(arg_of(mmr(&bad, 10, 4, &q, 3, 0.5, None, c)), "embeddings");
    assert_eq!(
        arg_of(MemoryIndex::new(&bad, 10, 4, c, DType::F32)),
        "embeddings"
    );
    let mut zero = e.clone();
    zero[4..8].fill(0.0);
    assert_eq!(arg_of(mmr(&zero, 10, 4, &q, 3, 0.5, None, c)), "embeddings");
    assert!(mmr(&zero, 10, 4, &q, 3, 0.5, None, Metric::Dot).is_ok());
    let big = vec![1e6f32; 40];
    assert_eq!(
        arg_of(MemoryIndex::new(&big, 10, 4, Metric::Dot, DType::F16)),
        "embeddings"
    );
    assert_eq!(arg_of(Metric::parse("l2")), "metric");
    assert_eq!(arg_of(DType::parse("int8")), "dtype");
    // An empty candidate list selects nothing.
    assert!(mmr(&e, 10, 4, &q, 3, 0.5, Some(&[]), c)
        .unwrap()
        .indices
        .is_empty());
}

/// A robot's memory: `rooms` random centres; episodes of `fpe` consecutive rows start at a
/// room centre plus an offset and drift by a random walk of `step` per element and frame; every
/// `dup`-th row repeats the previous one exactly (a robot standing still).
fn episodic(
    n: usize,
    dim: usize,
    step: f32,
    fpe: usize,
    rooms: usize,
    dup: usize,
    seed: u64,
) -> Vec<f32> {
    let mut r = Rng(seed | 1);
    let centres: Vec<f32> = (0..rooms * dim).map(|_| r.next()).collect();
    let mut out = vec![0f32; n * dim];
    let mut cur = vec![0f32; dim];
    for i in 0..n {
        if i % fpe == 0 {
            let room = ((r.next() + 1.0) * 1000.0) as usize % rooms;
            for (j, c) in cur.iter_mut().enumerate() {
                *c = centres[room * dim + j] + 0.8 * r.next();
            }
        } else if i % dup != 0 {
            cur.iter_mut().for_each(|c| *c += step * r.next());
        }
        out[i * dim..(i + 1) * dim].copy_from_slice(&cur);
    }
    out
}

/// Greedy MMR in f64, vectorised over rows (the same answer as `reference`, O(k n d)), cosine.
fn reference_fast(
    e: &[f32],
    dim: usize,
    q: &[f32],
    k: usize,
    lambda: f64,
    cands: &[usize],
) -> Vec<(usize, f64)> {
    reference_fast_metric(e, dim, q, k, lambda, cands, true)
}

/// [`reference_fast`] under cosine (`cosine`) or the dot metric.
fn reference_fast_metric(
    e: &[f32],
    dim: usize,
    q: &[f32],
    k: usize,
    lambda: f64,
    cands: &[usize],
    cosine: bool,
) -> Vec<(usize, f64)> {
    let unit = |v: &[f32]| {
        let n = if cosine {
            v.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt()
        } else {
            1.0
        };
        v.iter().map(|&x| x as f64 / n).collect::<Vec<f64>>()
    };
    let rows: Vec<Vec<f64>> = e.chunks(dim).map(unit).collect();
    let q = unit(q);
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let rel: Vec<f64> = rows.iter().map(|r| dot(r, &q)).collect();
    let mut maxsim = vec![f64::NEG_INFINITY; rows.len()];
    let mut picked = vec![false; rows.len()];
    let mut out = Vec::new();
    while out.len() < k.min(cands.len()) {
        let mut best: Option<(usize, f64)> = None;
        for &i in cands {
            if picked[i] {
                continue;
            }
            let red = if out.is_empty() { 0.0 } else { maxsim[i] };
            let s = lambda * rel[i] - (1.0 - lambda) * red;
            if best.is_none_or(|(bi, bs)| s > bs || (s == bs && i < bi)) {
                best = Some((i, s));
            }
        }
        let (j, s) = best.unwrap();
        picked[j] = true;
        out.push((j, s));
        for (m, r) in maxsim.iter_mut().zip(&rows) {
            *m = m.max(dot(r, &rows[j]));
        }
    }
    out
}

/// Episodes of near-duplicate frames (with exact duplicates) and room masks (scenario D): the
/// picks are the textbook greedy's.
#[test]
fn episodic_memories_match_reference() {
    for (case, (step, fpe, rooms, dup)) in [(0.01f32, 250usize, 8usize, 7usize), (0.03, 100, 5, 3)]
        .into_iter()
        .enumerate()
    {
        let (n, dim) = (12_000, 32);
        let e = episodic(n, dim, step, fpe, rooms, dup, 41 + case as u64);
        let mut q = e[(n / 3) * dim..(n / 3 + 1) * dim].to_vec();
        let mut r = Rng(77 + case as u64);
        q.iter_mut().for_each(|x| *x += 0.05 * r.next());
        let all: Vec<usize> = (0..n).collect();
        // Scenario D: every episode but the query's room (here: but every third episode).
        let other: Vec<usize> = (0..n).filter(|i| (i / fpe) % 3 != 1).collect();
        let other_i64: Vec<i64> = other.iter().map(|&i| i as i64).collect();
        let f32_idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
        for lambda in [0.3f32, 0.5, 0.7] {
            for k in [10usize, 40] {
                for (cands, c64) in [(&all, None), (&other, Some(&other_i64[..]))] {
                    let ctx = format!("case {case} lambda {lambda} k {k} mask {}", c64.is_some());
                    let want = reference_fast(&e, dim, &q, k, lambda as f64, cands);
                    let got = mmr(&e, n, dim, &q, k, lambda, c64, Metric::Cosine).unwrap();
                    assert_matches(&got.indices, &got.scores, &want, 1e-5, &ctx);
                    let got = f32_idx.mmr(&q, k, lambda, c64).unwrap();
                    assert_matches(
                        &got.indices,
                        &got.scores,
                        &want,
                        1e-5,
                        &format!("{ctx} index"),
                    );
                }
            }
        }
    }
}

/// A block refresh lowers the block's other stale rows to their group's bound (groups by
/// position for `mmr`, by row for the index, where every row is a candidate): on episodes, many
/// picks, with and without a mask, `mmr` and both index storages, the picks are the reference's
/// and the lowering happened; a masked index (groups by row, blocks by position) never lowers.
#[test]
fn block_lowering_matches_reference() {
    let (n, dim) = (20_000, 32);
    let e = episodic(n, dim, 0.03, 100, 5, 3, 123);
    let mut q = e[(n / 5) * dim..(n / 5 + 1) * dim].to_vec();
    let mut r = Rng(5);
    q.iter_mut().for_each(|x| *x += 0.05 * r.next());
    let all: Vec<usize> = (0..n).collect();
    let other: Vec<usize> = (0..n).filter(|i| (i / 100) % 3 != 1).collect();
    let other_i64: Vec<i64> = other.iter().map(|&i| i as i64).collect();
    let idx32 = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
    let idx16 = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F16).unwrap();
    // The f16 index is exact for what it stores: the normalised rows rounded to f16 (not
    // exactly unit length: raw dots on them, with the normalised query).
    let stored16: Vec<f32> = (0..n).flat_map(|g| idx16.row(g)).collect();
    let qs = q.iter().map(|x| x * x).sum::<f32>().sqrt();
    let qn: Vec<f32> = q.iter().map(|x| x / qs).collect();
    // Calls that lowered rows: mmr, the f32 index, the f16 index (unmasked), masked mmr.
    let mut lowered = [0usize; 4];
    for lambda in [0.5f32, 0.3] {
        for k in [10usize, 50] {
            for (cands, c64) in [(&all, None), (&other, Some(&other_i64[..]))] {
                let mask = c64.is_some();
                let ctx = format!("lambda {lambda} k {k} mask {mask}");
                let want = reference_fast(&e, dim, &q, k, lambda as f64, cands);
                let want16 =
                    reference_fast_metric(&stored16, dim, &qn, k, lambda as f64, cands, false);
                let (got, st) =
                    mmr_with_stats(&e, n, dim, &q, k, lambda, c64, Metric::Cosine).unwrap();
                assert_matches(&got.indices, &got.scores, &want, 1e-5, &ctx);
                lowered[if mask { 3 } else { 0 }] += (st.group_lowered > 0) as usize;
                for (i, idx, want) in [(1, &idx32, &want), (2, &idx16, &want16)] {
                    let (got, st) = idx.mmr_with_stats(&q, k, lambda, c64).unwrap();
                    let ctx = format!("{ctx} index {i}");
                    assert_matches(&got.indices, &got.scores, want, 1e-5, &ctx);
                    if mask {
                        assert_eq!(st.group_lowered, 0, "{ctx}: {st:?}");
                    } else {
                        lowered[i] += (st.group_lowered > 0) as usize;
                    }
                }
            }
        }
    }
    assert!(
        lowered.iter().all(|&c| c > 0),
        "calls that lowered: {lowered:?}"
    );
}

/// Both lazy frontiers against the reference: the block frontier, and the row frontier it hands
/// over to where the frontier turns flat (its bucket queue is used above 8192 candidates, a
/// single heap below); many picks, so that rows join in several tiers and fall through many
/// buckets; scores of both signs (lambda 0.3) and, under the dot metric, of any magnitude; exact
/// duplicates (equal keys: ties to the lowest row id); lambda 1 (keys are relevances); with and
/// without a mask; `mmr` and the f32 index.
#[test]
fn both_lazy_frontiers_match_reference() {
    let mut handed_over = [0usize; 2];
    for (n, clustered_rows, k) in [
        (24_000usize, false, 150),
        (6_000, true, 300),
        (60_000, true, 300),
    ] {
        let dim = if clustered_rows { 48 } else { 12 };
        let e = if clustered_rows {
            clustered(n, dim, 24, 0.6, 17)
        } else {
            episodic(n, dim, 0.05, 200, 6, 4, 99)
        };
        let mut q = e[(n / 2) * dim..(n / 2 + 1) * dim].to_vec();
        let mut r = Rng(5);
        q.iter_mut().for_each(|x| *x += 0.1 * r.next());
        let all: Vec<usize> = (0..n).collect();
        let masked: Vec<usize> = (0..n).filter(|i| i % 7 != 3).collect();
        let masked_i64: Vec<i64> = masked.iter().map(|&i| i as i64).collect();
        for (metric, tol) in [(Metric::Cosine, 1e-5), (Metric::Dot, 1e-4)] {
            let cosine = metric == Metric::Cosine;
            let idx = MemoryIndex::new(&e, n, dim, metric, DType::F32).unwrap();
            for lambda in [0.3f32, 0.5, 1.0] {
                for (cands, c64) in [(&all, None), (&masked, Some(&masked_i64[..]))] {
                    let ctx = format!(
                        "n {n} clustered {clustered_rows} {metric:?} lambda {lambda} mask {}",
                        c64.is_some()
                    );
                    let want = reference_fast_metric(&e, dim, &q, k, lambda as f64, cands, cosine);
                    let (got, st) = mmr_with_stats(&e, n, dim, &q, k, lambda, c64, metric).unwrap();
                    assert_matches(&got.indices, &got.scores, &want, tol, &ctx);
                    handed_over[st.row_frontier as usize] += 1;
                    let (got, st) = idx.mmr_with_stats(&q, k, lambda, c64).unwrap();
                    assert_matches(
                        &got.indices,
                        &got.scores,
                        &want,
                        tol,
                        &format!("{ctx} index"),
                    );
                    handed_over[st.row_frontier as usize] += 1;
                }
            }
        }
    }
    // Both frontiers ran (on these memories about a third of the calls hand over).
    assert!(handed_over[0] > 0 && handed_over[1] > 0, "{handed_over:?}");
}

/// Gaussian clusters as in `benches/mmr_side_by_side.py` (centres ~N(0, I), rows = centre +
/// 0.65 N(0, I), within-cluster cosine ~0.7; a Gaussian from the sum of four uniforms).
fn gaussian_clusters(n: usize, dim: usize, clusters: usize, seed: u64) -> Vec<f32> {
    let mut r = Rng(seed | 1);
    let mut gauss = move || (r.next() + r.next() + r.next() + r.next()) * 0.866;
    let centres: Vec<f32> = (0..clusters * dim).map(|_| gauss()).collect();
    let mut out = Vec::with_capacity(n * dim);
    for i in 0..n {
        let c = (i * 7919) % clusters;
        out.extend((0..dim).map(|j| centres[c * dim + j] + 0.65 * gauss()));
    }
    out
}

/// The f32 index's lazy phase on the row frontier: on Gaussian clusters its block pops bring
/// about one row each up to date, and the call hands over (`mmr`'s own hand-over is covered by
/// `both_lazy_frontiers_match_reference`).
#[test]
fn index_on_the_row_frontier_matches_reference() {
    let (n, dim, k) = (12_000, 384, 300);
    let e = gaussian_clusters(n, dim, 16, 3);
    let q = e[(n / 3) * dim..(n / 3 + 1) * dim].to_vec();
    let all: Vec<usize> = (0..n).collect();
    let want = reference_fast(&e, dim, &q, k, 0.5, &all);
    let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
    let (got, st) = idx.mmr_with_stats(&q, k, 0.5, None).unwrap();
    assert!(st.row_frontier, "{st:?}");
    assert_matches(&got.indices, &got.scores, &want, 1e-5, "f32 index");
}

/// On a memory of episodes, the group bounds settle stale rows without reading them (the counter
/// stays 0 where no group is tight enough, as on the clustered memory), with and without a mask,
/// for `mmr` and both index kinds (their picks are checked by `episodic_memories_match_reference`).
#[test]
fn group_bounds_engage_on_episodes() {
    let (n, dim, fpe) = (12_000, 64, 250);
    let e = episodic(n, dim, 0.01, fpe, 8, n + 1, 5);
    let q = e[(n / 3) * dim..(n / 3 + 1) * dim].to_vec();
    let other: Vec<i64> = (0..n as i64)
        .filter(|i| (i / fpe as i64) % 3 != 1)
        .collect();
    for cand in [None, Some(&other[..])] {
        let (_, st) = mmr_with_stats(&e, n, dim, &q, 20, 0.5, cand, Metric::Cosine).unwrap();
        assert!(st.group_settled > 0, "mmr {st:?}");
        for dtype in [DType::F32, DType::F16] {
            let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, dtype).unwrap();
            let (_, st) = idx.mmr_with_stats(&q, 20, 0.5, cand).unwrap();
            assert!(st.group_settled > 0, "{dtype:?} {st:?}");
        }
    }
    let c = clustered(n, dim, 50, 0.3, 21);
    let (_, st) = mmr_with_stats(&c, n, dim, &q, 20, 0.5, None, Metric::Cosine).unwrap();
    assert_eq!(st.group_settled, 0, "{st:?}");
}

/// A memory shaped like `benches/memory_bench.py`'s with a classical embedder: `bases` base
/// frames sharing a large positive component (high cosines between everything), each stored many
/// times with small noise, in random order (so no run of rows is an episode) except for the
/// first `runs` rows, stored in runs of 64 copies of one base.
fn near_duplicates_shuffled(
    n: usize,
    dim: usize,
    bases: usize,
    runs: usize,
    seed: u64,
) -> (Vec<f32>, Vec<usize>) {
    let mut r = Rng(seed | 1);
    let common: Vec<f32> = (0..dim).map(|_| 1.0 + 0.5 * r.next()).collect();
    let base: Vec<f32> = (0..bases * dim)
        .map(|i| common[i % dim] + 0.6 * r.next())
        .collect();
    let mut out = vec![0f32; n * dim];
    let mut which = vec![0usize; n];
    for i in 0..n {
        let b = if i < runs {
            i / 64 % bases
        } else {
            ((r.next() + 1.0) * 1e6) as usize % bases
        };
        which[i] = b;
        for j in 0..dim {
            out[i * dim + j] = base[b * dim + j] + 0.05 * r.next();
        }
    }
    (out, which)
}

/// Scenario D on such a memory (a quarter of the bases masked out): where a third of the rows
/// come in runs, the group bounds settle some rows and are then dropped part-way as settling too
/// few, while the batches grow to hundreds of rows; with no runs, `mmr` sets up no groups at all.
/// Either way the picks are the textbook greedy's, for `mmr` and the index.
#[test]
fn dropped_group_bounds_keep_the_picks() {
    let (n, dim) = (20_000, 48);
    for runs in [n / 3, 0] {
        let (e, which) = near_duplicates_shuffled(n, dim, 400, runs, 9);
        let other: Vec<usize> = (0..n).filter(|&i| which[i] % 4 != 1).collect();
        let other_i64: Vec<i64> = other.iter().map(|&i| i as i64).collect();
        let f32_idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
        let mut r = Rng(5);
        let (mut dropped, mut kept) = ([0usize; 2], [0usize; 2]);
        for qi in 0..3 {
            let mut q = e[(qi * 997 % n) * dim..(qi * 997 % n + 1) * dim].to_vec();
            q.iter_mut().for_each(|x| *x += 0.05 * r.next());
            for k in [10usize, 50] {
                let ctx = format!("runs {runs} q{qi} k{k}");
                let want = reference_fast(&e, dim, &q, k, 0.5, &other);
                let c = Some(&other_i64[..]);
                let (got, st) = mmr_with_stats(&e, n, dim, &q, k, 0.5, c, Metric::Cosine).unwrap();
                assert_matches(&got.indices, &got.scores, &want, 1e-5, &ctx);
                if runs == 0 {
                    assert_eq!(st.group_settled, 0, "{ctx} {st:?}");
                }
                let (got2, st2) = f32_idx.mmr_with_stats(&q, k, 0.5, c).unwrap();
                assert_matches(
                    &got2.indices,
                    &got2.scores,
                    &want,
                    1e-5,
                    &format!("{ctx} idx"),
                );
                for (i, st) in [st, st2].iter().enumerate() {
                    if st.groups_dropped && st.group_settled > 0 {
                        dropped[i] += 1;
                    } else if !st.groups_dropped {
                        kept[i] += 1;
                    }
                }
            }
        }
        if runs > 0 {
            assert!(dropped[0] > 0 && dropped[1] > 0, "dropped {dropped:?}");
            assert!(kept[0] > 0 && kept[1] > 0, "kept {kept:?}");
        }
    }
}

/// Steps settled by a streaming sweep instead of the lazy frontier (a step whose frontier has
/// read a share of the candidates with its top still stale): on the masked near-duplicates of
/// scenario D (every row's score bunched within a few hundredths, so that a step must look at
/// most rows), with exact duplicates (equal scores: ties to the lowest row id), and on episodes
/// (group bounds in play: the sweep refreshes through them). Sweeps happen on the block frontier
/// and after the hand-over to the row frontier, for `mmr` and the f32 index, and the picks are
/// the textbook greedy's.
#[test]
fn sweeps_match_reference() {
    let (n, dim) = (20_000, 48);
    let (mut e, which) = near_duplicates_shuffled(n, dim, 400, 0, 13);
    // Every fifth row an exact copy of the one before it.
    for i in (5..n).step_by(5) {
        e.copy_within((i - 1) * dim..i * dim, i * dim);
    }
    let other: Vec<usize> = (0..n).filter(|&i| which[i] % 4 != 1).collect();
    let ep = episodic(n, dim, 0.01, 250, 8, 7, 3);
    let ep_other: Vec<usize> = (0..n).filter(|i| (i / 250) % 3 != 1).collect();
    let mut r = Rng(11);
    // Per memory: calls that swept; of them, those that swept on the row frontier, and those in
    // which group bounds settled rows (in a sweep or on the frontier: `Stats` does not tell).
    let mut swept = [[0usize; 3]; 2];
    for (mi, (e, cands)) in [(&e, &other), (&ep, &ep_other)].into_iter().enumerate() {
        let c64: Vec<i64> = cands.iter().map(|&i| i as i64).collect();
        let idx = MemoryIndex::new(e, n, dim, Metric::Cosine, DType::F32).unwrap();
        for qi in 0..3 {
            let at = (qi * 7001 + 17) % n;
            let mut q = e[at * dim..(at + 1) * dim].to_vec();
            q.iter_mut().for_each(|x| *x += 0.05 * r.next());
            for (lambda, k) in [(0.5f32, 10usize), (0.5, 40), (0.3, 25)] {
                let want = reference_fast(e, dim, &q, k, lambda as f64, cands);
                for (mask, c) in [(true, Some(&c64[..])), (false, None)] {
                    let want_all;
                    let want = if mask {
                        &want
                    } else {
                        let all: Vec<usize> = (0..n).collect();
                        want_all = reference_fast(e, dim, &q, k, lambda as f64, &all);
                        &want_all
                    };
                    let ctx = format!("memory {mi} q{qi} lambda {lambda} k {k} mask {mask}");
                    let (got, st) =
                        mmr_with_stats(e, n, dim, &q, k, lambda, c, Metric::Cosine).unwrap();
                    assert_matches(&got.indices, &got.scores, want, 1e-5, &ctx);
                    let (got2, st2) = idx.mmr_with_stats(&q, k, lambda, c).unwrap();
                    assert_matches(
                        &got2.indices,
                        &got2.scores,
                        want,
                        1e-5,
                        &format!("{ctx} idx"),
                    );
                    for st in [st, st2] {
                        if st.sweeps > 0 {
                            swept[mi][0] += 1;
                            swept[mi][1] += (st.row_sweeps > 0) as usize;
                            swept[mi][2] += (st.group_settled > 0) as usize;
                        }
                    }
                }
            }
        }
    }
    assert!(
        swept[0][0] > 0 && swept[0][1] > 0,
        "near-duplicates: {swept:?}"
    );
    assert!(swept[1][0] > 0 && swept[1][2] > 0, "episodes: {swept:?}");
}

/// Every candidate picked (k above the number of candidates; 12k rows: the row frontier in bucket
/// mode, 6k: one heap), with sweeps on the row frontier: each row exactly once, the first picks
/// the reference's. A row a sweep picks while it waits in a bucket list or in the heap must
/// never come back.
#[test]
fn sweeps_to_the_last_candidate_pick_each_row_once() {
    for n in [12_000, 6_000] {
        sweeps_pick_each_row_once(n);
    }
}

fn sweeps_pick_each_row_once(n: usize) {
    let dim = 24;
    let (e, which) = near_duplicates_shuffled(n, dim, 300, 0, 21);
    let other: Vec<usize> = (0..n).filter(|&i| which[i] % 5 != 2).collect();
    let c64: Vec<i64> = other.iter().map(|&i| i as i64).collect();
    let q = e[(n / 2) * dim..(n / 2 + 1) * dim].to_vec();
    let want = reference_fast(&e, dim, &q, 200, 0.5, &other);
    let idx = MemoryIndex::new(&e, n, dim, Metric::Cosine, DType::F32).unwrap();
    // More picks asked for than there are candidates: the call ends when none is left.
    let k = other.len() + 3;
    let mut swept_rows = 0;
    for (name, (got, st)) in [
        (
            "mmr",
            mmr_with_stats(&e, n, dim, &q, k, 0.5, Some(&c64), Metric::Cosine).unwrap(),
        ),
        ("index", idx.mmr_with_stats(&q, k, 0.5, Some(&c64)).unwrap()),
    ] {
        let mut seen = vec![false; n];
        for &g in &got.indices {
            assert!(!seen[g as usize], "n {n} {name}: row {g} picked twice");
            seen[g as usize] = true;
        }
        assert_eq!(got.indices.len(), other.len(), "n {n} {name}");
        assert!(
            other.iter().all(|&i| seen[i]),
            "n {n} {name}: a candidate missed"
        );
        assert_matches(&got.indices[..200], &got.scores[..200], &want, 1e-5, name);
        swept_rows += st.row_sweeps;
    }
    assert!(swept_rows > 0, "n {n}: no sweep on the row frontier");
}
