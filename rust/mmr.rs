//! Exact greedy Maximal Marginal Relevance (Carbonell & Goldstein, SIGIR 1998), the sampler of
//! Select2Plan (paper, Methodology > Sampler):
//!
//! ```text
//! MMR(Q, M, C) = argmax_{i in M \ C} [ lambda * rel(i) - (1 - lambda) * max_{j in C} sim(i, j) ]
//! ```
//!
//! with the max over an empty `C` taken as 0, ties to the lowest index, and `scores` reported at
//! selection time. The answer is the same as the textbook loop's; it is only cheaper to get:
//!
//! * **Fused streaming passes.** The relevance pass reads every row once and computes the dot with
//!   the query and the row norm together; the refresh pass reads every row once more and brings
//!   every item's `max sim` up to date against the first selection.
//! * **Lazy greedy evaluation** (Minoux 1978). Once `C` is non-empty, adding items to `C` can only
//!   raise `max sim`, so an item's score can only fall: a stale score is an upper bound. Items sit
//!   in a max-heap keyed by their (possibly stale) score (the best few thousand; the rest join in
//!   tiers only if the heap's top falls below them); the top is re-evaluated against the
//!   selections it has not seen yet and pushed back, until the top is current, which is then the
//!   exact argmax. Usually only a handful of rows are touched per step instead of the whole memory.
//! * Re-evaluations run in small parallel batches; each one reads a row once and catches it up on
//!   every selection it missed, so the total work never exceeds the plain incremental algorithm's.
//!
//! [`crate::index::MemoryIndex`] replaces the first pass by one over an int8 sketch (a quarter of
//! the bytes) and, for float32 storage, the second by one over an f16 copy (half), both with
//! rigorous error bounds, so that only rows the bounds cannot rule out are read in full.

use crate::error::{CoreError, Result};
use crate::kernels;
use rayon::prelude::*;
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::sync::Mutex;

/// Rows per rayon task in the streaming passes: enough tasks to balance the threads, each big
/// enough to amortise its scheduling (at most 2048 rows).
pub(crate) fn chunk_rows(m: usize) -> usize {
    (m / (8 * rayon::current_num_threads().max(1))).clamp(64, 2048)
}

/// Lazy re-evaluation batches at least this large run in parallel.
const PAR_BATCH: usize = 32;

/// Per-call buffers of fewer slots than this are filled on the calling thread: a parallel fill
/// only pays for itself where page faults dominate (millions of rows).
const PAR_FILL: usize = 1 << 16;

/// Runs `op` on a thread of rayon's pool and returns its result. A call from outside the pool
/// (Python's thread) then pays one hand-over for the whole MMR instead of one blocking hand-over
/// and wake-up per parallel step (the passes, the frontier, each large lazy batch): inside the
/// pool, a parallel step runs on the calling worker and the others join in as they wake.
pub(crate) fn in_pool<R: Send>(op: impl FnOnce() -> R + Send) -> R {
    if rayon::current_thread_index().is_some() {
        return op();
    }
    rayon::scope(|_| op())
}

/// How relevance and similarity are measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Metric {
    /// Cosine similarity: rows and query are normalised.
    Cosine,
    /// Raw inner product.
    Dot,
}

impl Metric {
    /// Parses `"cosine"` or `"dot"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "cosine" => Ok(Metric::Cosine),
            "dot" => Ok(Metric::Dot),
            other => Err(CoreError::invalid(
                "metric",
                format!("must be \"cosine\" or \"dot\", got {other:?}"),
            )),
        }
    }

    /// The name [`Metric::parse`] accepts.
    pub fn name(self) -> &'static str {
        match self {
            Metric::Cosine => "cosine",
            Metric::Dot => "dot",
        }
    }
}

/// The picks of one MMR call, in selection order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Selection {
    /// Row indices into the memory.
    pub indices: Vec<i64>,
    /// MMR score of each pick at the moment it was selected.
    pub scores: Vec<f32>,
}

/// Read access to full-precision rows, as the engine needs it.
pub(crate) trait Rows: Sync {
    /// `dot(row g, v)` computed in f32.
    fn dot_row(&self, g: usize, v: &[f32]) -> f32;
    /// `(dot(row g, x), dot(row g, y))` in one read of the row.
    fn dot2_row(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32);
    /// `(dot_row(g, x), dot_row(g, y))` bit for bit (unlike `dot2_row`, whose rounding may
    /// differ), in one read of the row where a kernel allows it.
    fn dot_row_pair(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32) {
        (self.dot_row(g, x), self.dot_row(g, y))
    }
    /// Row `g` decoded to f32 into `out`.
    fn decode_row(&self, g: usize, out: &mut [f32]);
}

/// A borrowed row-major f32 matrix.
pub(crate) struct F32Rows<'a> {
    pub data: &'a [f32],
    pub dim: usize,
}

impl F32Rows<'_> {
    #[inline]
    pub fn row(&self, g: usize) -> &[f32] {
        &self.data[g * self.dim..(g + 1) * self.dim]
    }
}

impl Rows for F32Rows<'_> {
    #[inline]
    fn dot_row(&self, g: usize, v: &[f32]) -> f32 {
        kernels::dot(self.row(g), v)
    }
    #[inline]
    fn dot2_row(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32) {
        kernels::dot2(self.row(g), x, y)
    }
    #[inline]
    fn dot_row_pair(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32) {
        // `kernels::dot2` rounds each dot exactly as `kernels::dot` does.
        kernels::dot2(self.row(g), x, y)
    }
    fn decode_row(&self, g: usize, out: &mut [f32]) {
        out.copy_from_slice(self.row(g));
    }
}

/// Per-candidate state of the lazy greedy search.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Slot {
    /// Relevance: exact when `rel_exact`, else an upper bound.
    pub rel: f32,
    /// Exact max similarity to the first `seen` selections (-inf before any).
    pub maxsim: f32,
    pub seen: u32,
    pub rel_exact: bool,
    pub selected: bool,
}

impl Slot {
    pub fn exact(rel: f32) -> Self {
        Slot {
            rel,
            maxsim: f32::NEG_INFINITY,
            seen: 0,
            rel_exact: true,
            selected: false,
        }
    }
    pub fn bound(rel_ub: f32) -> Self {
        Slot {
            rel_exact: false,
            ..Slot::exact(rel_ub)
        }
    }
}

/// Heap entry: larger score first, then lower global index (the tie rule).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Entry {
    pub score: f32,
    pub gidx: u32,
    pub pos: u32,
}

impl Ord for Entry {
    fn cmp(&self, other: &Self) -> Ordering {
        self.score
            .total_cmp(&other.score)
            .then_with(|| other.gidx.cmp(&self.gidx))
    }
}
impl PartialOrd for Entry {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl PartialEq for Entry {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Entry {}

/// The MMR score; `+ 0.0` turns -0.0 into 0.0 so equal scores compare equal.
#[inline]
pub(crate) fn score(lambda: f32, rel: f32, maxsim: f32, nsel: usize) -> f32 {
    if nsel == 0 || lambda == 1.0 {
        lambda * rel + 0.0
    } else {
        lambda * rel - (1.0 - lambda) * maxsim + 0.0
    }
}

/// Checks `k`, `lambda_` and the candidate list; returns the candidates as u32 row ids.
pub(crate) fn check_common(
    n: usize,
    k: usize,
    lambda: f32,
    candidates: Option<&[i64]>,
) -> Result<Option<Vec<u32>>> {
    if k == 0 {
        return Err(CoreError::invalid("k", "must be at least 1, got 0"));
    }
    if !lambda.is_finite() || !(0.0..=1.0).contains(&lambda) {
        return Err(CoreError::invalid(
            "lambda_",
            format!("must be in [0, 1], got {lambda}"),
        ));
    }
    let Some(cands) = candidates else {
        return Ok(None);
    };
    let mut seen = vec![0u64; n.div_ceil(64)];
    let mut out = Vec::with_capacity(cands.len());
    for &c in cands {
        if c < 0 || c as u64 >= n as u64 {
            return Err(CoreError::invalid(
                "candidates",
                format!("index {c} is out of range for a memory of {n} rows"),
            ));
        }
        let c = c as usize;
        let (w, b) = (c / 64, 1u64 << (c % 64));
        if seen[w] & b != 0 {
            return Err(CoreError::invalid(
                "candidates",
                format!("index {c} appears more than once"),
            ));
        }
        seen[w] |= b;
        out.push(c as u32);
    }
    Ok(Some(out))
}

/// Checks the number of rows the engine can address.
pub(crate) fn check_rows(n: usize, dim: usize) -> Result<()> {
    if n == 0 {
        return Err(CoreError::invalid(
            "embeddings",
            "the memory is empty (0 rows)",
        ));
    }
    if dim == 0 {
        return Err(CoreError::invalid("embeddings", "rows have dimension 0"));
    }
    if n >= u32::MAX as usize {
        return Err(CoreError::invalid(
            "embeddings",
            format!("at most {} rows are supported, got {n}", u32::MAX - 1),
        ));
    }
    Ok(())
}

/// Validates a query and prepares it for `metric` (normalised under cosine).
pub(crate) fn prepare_query(query: &[f32], dim: usize, metric: Metric) -> Result<Vec<f32>> {
    if query.len() != dim {
        return Err(CoreError::invalid(
            "query",
            format!("has dimension {}, the memory has {dim}", query.len()),
        ));
    }
    if let Some(i) = query.iter().position(|x| !x.is_finite()) {
        return Err(CoreError::invalid(
            "query",
            format!("element {i} is {} (NaN and inf are not allowed)", query[i]),
        ));
    }
    match metric {
        Metric::Dot => Ok(query.to_vec()),
        Metric::Cosine => {
            let norm = query
                .iter()
                .map(|&x| x as f64 * x as f64)
                .sum::<f64>()
                .sqrt();
            if norm == 0.0 {
                return Err(CoreError::invalid(
                    "query",
                    "is a zero vector: cosine similarity is undefined",
                ));
            }
            Ok(query.iter().map(|&x| (x as f64 / norm) as f32).collect())
        }
    }
}

/// Per-call buffers, pooled: for a memory of millions of rows, fresh allocations would cost page
/// faults on every call. Each holds ~24 bytes per candidate row.
#[derive(Default)]
pub(crate) struct Scratch {
    pub slots: Vec<Slot>,
    pub inv_norm: Vec<f32>,
    pub keys: Vec<f32>,
}

static POOL: Mutex<Vec<Scratch>> = Mutex::new(Vec::new());

impl Scratch {
    /// A scratch from the pool (or a new one).
    pub fn take() -> Scratch {
        POOL.lock()
            .ok()
            .and_then(|mut p| p.pop())
            .unwrap_or_default()
    }

    /// Returns the buffers to the pool (it keeps as many as there are worker threads).
    pub fn give(self) {
        if let Ok(mut p) = POOL.lock() {
            if p.len() < rayon::current_num_threads().clamp(1, 4) {
                p.push(self);
            }
        }
    }

    /// Sets the buffers to `m` slots (`with_inv`: also `m` inverse norms), reusing the
    /// allocations and filling them in parallel.
    pub fn reset(&mut self, m: usize, with_inv: bool) {
        fn fill<T: Copy + Send + Sync>(v: &mut Vec<T>, m: usize, value: T) {
            v.clear();
            if m < PAR_FILL {
                v.resize(m, value);
            } else {
                v.par_extend(rayon::iter::repeat_n(value, m));
            }
        }
        fill(&mut self.slots, m, Slot::exact(0.0));
        fill(&mut self.inv_norm, if with_inv { m } else { 0 }, 1.0);
        fill(&mut self.keys, m, f32::NEG_INFINITY);
    }
}

/// The lazy greedy engine over `m` candidate positions.
pub(crate) struct Engine<'a, R: Rows> {
    pub rows: &'a R,
    pub dim: usize,
    /// Position -> row id; `None` means every row, in order.
    pub cand: Option<&'a [u32]>,
    pub q: &'a [f32],
    pub lambda: f32,
    pub k: usize,
    /// `slots`, `inv_norm` (per-position 1/|row| on the `mmr` path under cosine, else empty) and
    /// `keys` (per-position frontier keys).
    pub sc: Scratch,
    pub sel_vecs: Vec<Vec<f32>>,
    pub out: Selection,
    pub stats: Stats,
}

#[inline]
pub(crate) fn gidx(cand: Option<&[u32]>, p: usize) -> usize {
    match cand {
        Some(c) => c[p] as usize,
        None => p,
    }
}

/// Brings one slot up to date with every selection so far; returns its exact score.
#[inline]
fn refresh_slot<R: Rows>(
    rows: &R,
    g: usize,
    inv: f32,
    q: &[f32],
    lambda: f32,
    sel_vecs: &[Vec<f32>],
    slot: &mut Slot,
) -> f32 {
    let mut seen = slot.seen as usize;
    if !slot.rel_exact {
        slot.rel = if lambda == 0.0 {
            0.0
        } else if lambda < 1.0 && seen < sel_vecs.len() {
            // Relevance and the first missing similarity in one read of the row.
            let (r, s) = rows.dot2_row(g, q, &sel_vecs[seen]);
            if s * inv > slot.maxsim {
                slot.maxsim = s * inv;
            }
            seen += 1;
            r * inv
        } else {
            rows.dot_row(g, q) * inv
        };
        slot.rel_exact = true;
    }
    if lambda < 1.0 {
        // Two missed selections per read of the row, each dot exactly as `dot_row` computes it.
        let mut pairs = sel_vecs[seen..].chunks_exact(2);
        for pair in &mut pairs {
            let (a, b) = rows.dot_row_pair(g, &pair[0], &pair[1]);
            let s = (a * inv).max(b * inv);
            if s > slot.maxsim {
                slot.maxsim = s;
            }
        }
        if let [v] = pairs.remainder() {
            let s = rows.dot_row(g, v) * inv;
            if s > slot.maxsim {
                slot.maxsim = s;
            }
        }
        slot.seen = sel_vecs.len() as u32;
    }
    score(lambda, slot.rel, slot.maxsim, sel_vecs.len())
}

impl<'a, R: Rows> Engine<'a, R> {
    /// An engine over `m` positions with fresh (pooled) buffers.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        rows: &'a R,
        dim: usize,
        cand: Option<&'a [u32]>,
        q: &'a [f32],
        lambda: f32,
        k: usize,
        m: usize,
        with_inv: bool,
    ) -> Self {
        let mut sc = Scratch::take();
        sc.reset(m, with_inv);
        Engine {
            rows,
            dim,
            cand,
            q,
            lambda,
            k,
            sc,
            sel_vecs: Vec::new(),
            out: Selection::default(),
            stats: Stats::default(),
        }
    }

    /// Hands the picks back and the buffers to the pool.
    pub fn finish(self) -> (Selection, Stats) {
        self.sc.give();
        (self.out, self.stats)
    }

    #[inline]
    fn inv(&self, p: usize) -> f32 {
        if self.sc.inv_norm.is_empty() {
            1.0
        } else {
            self.sc.inv_norm[p]
        }
    }

    #[inline]
    fn is_current(&self, p: usize) -> bool {
        let s = &self.sc.slots[p];
        s.rel_exact && (self.lambda == 1.0 || s.seen as usize == self.sel_vecs.len())
    }

    /// Adds position `p` to the selection with its score at selection time.
    pub fn select(&mut self, p: usize, score: f32) {
        let g = gidx(self.cand, p);
        self.sc.slots[p].selected = true;
        self.sc.keys[p] = f32::NEG_INFINITY;
        if self.lambda < 1.0 {
            let mut v = vec![0f32; self.dim];
            self.rows.decode_row(g, &mut v);
            let inv = self.inv(p);
            if inv != 1.0 {
                v.iter_mut().for_each(|x| *x *= inv);
            }
            self.sel_vecs.push(v);
        } else {
            // Similarities are never needed at lambda = 1; keep the count right.
            self.sel_vecs.push(Vec::new());
        }
        self.out.indices.push(g as i64);
        self.out.scores.push(score);
    }

    /// Refreshes every unselected slot that `pred(p, slot, key)` accepts, in one parallel sweep,
    /// writing each one's exact score into its key; returns the best of them (ties to the lowest
    /// row id) and how many there were.
    pub fn refresh_where<P>(&mut self, pred: P) -> (Option<(usize, f32)>, usize)
    where
        P: Fn(usize, &Slot, f32) -> bool + Sync,
    {
        let (rows, q, lambda, cand) = (self.rows, self.q, self.lambda, self.cand);
        let sel_vecs = &self.sel_vecs;
        let inv_norm = &self.sc.inv_norm;
        let per_task = chunk_rows(self.sc.slots.len());
        let (best, count) = self
            .sc
            .slots
            .par_chunks_mut(per_task)
            .zip(self.sc.keys.par_chunks_mut(per_task))
            .enumerate()
            .map(|(c, (chunk, keys))| {
                let mut best: Option<Entry> = None;
                let mut count = 0usize;
                for (o, (slot, key)) in chunk.iter_mut().zip(keys.iter_mut()).enumerate() {
                    let p = c * per_task + o;
                    if slot.selected || !pred(p, slot, *key) {
                        continue;
                    }
                    let g = gidx(cand, p);
                    let inv = if inv_norm.is_empty() {
                        1.0
                    } else {
                        inv_norm[p]
                    };
                    let s = refresh_slot(rows, g, inv, q, lambda, sel_vecs, slot);
                    *key = s;
                    count += 1;
                    best = best.max(Some(Entry {
                        score: s,
                        gidx: g as u32,
                        pos: p as u32,
                    }));
                }
                (best, count)
            })
            .reduce(|| (None, 0), |a, b| (a.0.max(b.0), a.1 + b.1));
        self.stats.lazy_evals += count;
        (best.map(|e| (e.pos as usize, e.score)), count)
    }

    /// One streaming pass that brings every unselected slot up to date (keys = exact scores).
    pub fn full_refresh(&mut self) {
        let (rows, q, lambda, cand) = (self.rows, self.q, self.lambda, self.cand);
        let sel_vecs = &self.sel_vecs;
        let inv_norm = &self.sc.inv_norm;
        let rows_per_task = chunk_rows(self.sc.slots.len());
        self.sc
            .slots
            .par_chunks_mut(rows_per_task)
            .zip(self.sc.keys.par_chunks_mut(rows_per_task))
            .enumerate()
            .for_each(|(c, (chunk, keys))| {
                let base = c * rows_per_task;
                for (o, (slot, key)) in chunk.iter_mut().zip(keys.iter_mut()).enumerate() {
                    if slot.selected {
                        continue;
                    }
                    let p = base + o;
                    let inv = if inv_norm.is_empty() {
                        1.0
                    } else {
                        inv_norm[p]
                    };
                    *key = refresh_slot(rows, gidx(cand, p), inv, q, lambda, sel_vecs, slot);
                }
            });
        self.stats.full_passes += 1;
    }

    /// Keys = each unselected slot's relevance value (exact or an upper bound).
    pub fn keys_from_rel(&mut self) {
        self.sc
            .keys
            .par_iter_mut()
            .zip(self.sc.slots.par_iter())
            .for_each(|(k, s)| {
                *k = if s.selected {
                    f32::NEG_INFINITY
                } else {
                    s.rel + 0.0
                }
            });
    }

    /// The frontier over the current keys: a heap of the most promising few thousand entries;
    /// the rest (all strictly below `tau`) stay in `keys` until the heap's top falls below `tau`,
    /// and then come in tier by tier (each four times larger).
    pub fn frontier(&self) -> Frontier {
        let mut front = Frontier {
            heap: BinaryHeap::new(),
            tau: f32::INFINITY,
            tier: 4096.max(64 * self.k) / 4,
            cold_pending: true,
        };
        self.refill(&mut front);
        front
    }

    /// Moves the next tier of keys (those in `[tau', tau)`) into the heap.
    fn refill(&self, front: &mut Frontier) {
        let keys = &self.sc.keys;
        let cand = self.cand;
        front.tier = front.tier.saturating_mul(4);
        let tau = front.tau;
        let below = |k: f32| k < tau && k != f32::NEG_INFINITY;
        // The new threshold from an evenly spaced sample of the remaining keys.
        let step = (keys.len() / 4096).max(1);
        let new_tau = if keys.len() <= front.tier {
            f32::NEG_INFINITY
        } else {
            let mut sample: Vec<f32> = keys
                .iter()
                .step_by(step)
                .copied()
                .filter(|&k| below(k))
                .collect();
            // The (tier / step)-th largest sampled key: a selection, not a sort (the same value).
            let at = front.tier / step;
            if at < sample.len() {
                *sample.select_nth_unstable_by(at, |a, b| b.total_cmp(a)).1
            } else {
                f32::NEG_INFINITY
            }
        };
        let tier: Vec<Entry> = keys
            .par_iter()
            .enumerate()
            .filter(|(_, &k)| below(k) && k >= new_tau)
            .map(|(p, &k)| Entry {
                score: k,
                gidx: gidx(cand, p) as u32,
                pos: p as u32,
            })
            .collect();
        front.heap.extend(tier);
        front.tau = new_tau;
        front.cold_pending = new_tau != f32::NEG_INFINITY;
    }

    /// The frontier's top, once no key left outside the heap can beat it.
    fn top(&self, front: &mut Frontier) -> Option<Entry> {
        while front.cold_pending && front.heap.peek().is_none_or(|e| e.score < front.tau) {
            self.refill(front);
        }
        front.heap.peek().copied()
    }

    /// Lazy greedy selection from the current keys until `k` picks or no candidates remain.
    ///
    /// Stale entries at the top are re-evaluated in small parallel batches (doubling while the
    /// top stays stale); a current entry at the top is the exact argmax and is selected.
    pub fn run_lazy(&mut self) {
        let mut front = self.frontier();
        let mut batch: Vec<Entry> = Vec::new();
        let mut want = 1usize;
        while self.out.indices.len() < self.k {
            batch.clear();
            while batch.len() < want {
                let Some(top) = self.top(&mut front) else {
                    break;
                };
                if self.is_current(top.pos as usize) {
                    break;
                }
                batch.push(front.heap.pop().expect("peeked"));
            }
            if batch.is_empty() {
                let Some(top) = self.top(&mut front) else {
                    break;
                };
                front.heap.pop();
                self.select(top.pos as usize, top.score);
                want = 1;
                continue;
            }
            self.refresh_batch(&mut batch);
            front.heap.extend(batch.iter().copied());
            want = (want * 2).min(512);
        }
    }

    /// Refreshes the slots of `batch` (distinct positions) in parallel and updates the scores.
    fn refresh_batch(&mut self, batch: &mut [Entry]) {
        self.stats.lazy_evals += batch.len();
        let (rows, q, lambda) = (self.rows, self.q, self.lambda);
        let sel_vecs = &self.sel_vecs;
        if batch.len() < PAR_BATCH {
            // Too little work to pay for waking the other threads.
            for e in batch.iter_mut() {
                let p = e.pos as usize;
                let inv = self.inv(p);
                let slot = &mut self.sc.slots[p];
                e.score = refresh_slot(rows, e.gidx as usize, inv, q, lambda, sel_vecs, slot);
            }
            return;
        }
        let mut work: Vec<(Entry, Slot, f32)> = batch
            .iter()
            .map(|e| (*e, self.sc.slots[e.pos as usize], self.inv(e.pos as usize)))
            .collect();
        // Row order: neighbouring rows (one episode's frames) are read from memory together.
        work.sort_unstable_by_key(|w| w.0.gidx);
        work.par_iter_mut()
            .with_min_len(8)
            .for_each(|(e, slot, inv)| {
                e.score = refresh_slot(rows, e.gidx as usize, *inv, q, lambda, sel_vecs, slot);
            });
        for ((e, slot, _), b) in work.into_iter().zip(batch.iter_mut()) {
            self.sc.slots[e.pos as usize] = slot;
            *b = e;
        }
    }
}

/// The lazy-greedy priority queue (see [`Engine::frontier`]).
pub(crate) struct Frontier {
    heap: BinaryHeap<Entry>,
    /// Every key not yet in the heap is below `tau`.
    tau: f32,
    /// Size of the last tier taken in.
    tier: usize,
    cold_pending: bool,
}

/// Exact greedy MMR over a row-major `n x dim` f32 matrix, read in place (no copy of it).
///
/// Returns the picks in selection order, at most `min(k, number of candidates)` of them.
#[allow(clippy::too_many_arguments)]
pub fn mmr(
    embeddings: &[f32],
    n: usize,
    dim: usize,
    query: &[f32],
    k: usize,
    lambda: f32,
    candidates: Option<&[i64]>,
    metric: Metric,
) -> Result<Selection> {
    Ok(mmr_with_stats(embeddings, n, dim, query, k, lambda, candidates, metric)?.0)
}

/// Work counters of one call: how many rows were evaluated lazily and how many full passes ran.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Stats {
    pub lazy_evals: usize,
    pub full_passes: usize,
}

/// [`mmr`] plus its [`Stats`].
#[allow(clippy::too_many_arguments)]
pub fn mmr_with_stats(
    embeddings: &[f32],
    n: usize,
    dim: usize,
    query: &[f32],
    k: usize,
    lambda: f32,
    candidates: Option<&[i64]>,
    metric: Metric,
) -> Result<(Selection, Stats)> {
    check_rows(n, dim)?;
    if embeddings.len() != n * dim {
        return Err(CoreError::invalid(
            "embeddings",
            format!("holds {} values, expected {n} x {dim}", embeddings.len()),
        ));
    }
    let cand = check_common(n, k, lambda, candidates)?;
    let q = prepare_query(query, dim, metric)?;
    let rows = F32Rows {
        data: embeddings,
        dim,
    };
    let cand_ref = cand.as_deref();
    let m = cand_ref.map_or(n, |c| c.len());
    if m == 0 {
        return Ok((Selection::default(), Stats::default()));
    }
    in_pool(|| run_f32(&rows, cand_ref, &q, k, lambda, m, metric))
}

/// The engine of [`mmr_with_stats`] on validated input (`m` > 0 candidates).
fn run_f32(
    rows: &F32Rows<'_>,
    cand_ref: Option<&[u32]>,
    q: &[f32],
    k: usize,
    lambda: f32,
    m: usize,
    metric: Metric,
) -> Result<(Selection, Stats)> {
    let dim = rows.dim;
    let cosine = metric == Metric::Cosine;
    let mut eng = Engine::new(rows, dim, cand_ref, q, lambda, k, m, cosine);

    // Pass 1: relevance and norms in one read of each candidate row, fused with the step-1
    // argmax of lambda * rel (C is empty), ties to the lowest row id.
    let qr = q;
    let pass1 =
        |base: usize, s: &mut [Slot], mut inv: Option<&mut [f32]>| -> Result<Option<Entry>> {
            let mut best: Option<Entry> = None;
            for (o, slot) in s.iter_mut().enumerate() {
                let p = base + o;
                let g = gidx(cand_ref, p);
                let row = rows.row(g);
                let (d, sq) = kernels::dot_and_sqnorm(row, qr);
                if !sq.is_finite() || !d.is_finite() {
                    return Err(bad_row(row, g));
                }
                let rel = if let Some(inv) = inv.as_deref_mut() {
                    if sq == 0.0 {
                        return Err(CoreError::invalid(
                            "embeddings",
                            format!(
                                "row {g} is a zero vector: cosine similarity is undefined \
                             (drop the row or use metric=\"dot\")"
                            ),
                        ));
                    }
                    let r = 1.0 / sq.sqrt();
                    inv[o] = r;
                    d * r
                } else {
                    d
                };
                *slot = Slot::exact(rel);
                best = best.max(Some(Entry {
                    score: score(lambda, rel, 0.0, 0),
                    gidx: g as u32,
                    pos: p as u32,
                }));
            }
            Ok(best)
        };
    let best = |a: Result<Option<Entry>>, b: Result<Option<Entry>>| Ok(a?.max(b?));
    let chunk = chunk_rows(m);
    let first = if cosine {
        let sc = &mut eng.sc;
        sc.slots
            .par_chunks_mut(chunk)
            .zip(sc.inv_norm.par_chunks_mut(chunk))
            .enumerate()
            .map(|(c, (s, inv))| pass1(c * chunk, s, Some(inv)))
            .reduce(|| Ok(None), best)
    } else {
        eng.sc
            .slots
            .par_chunks_mut(chunk)
            .enumerate()
            .map(|(c, s)| pass1(c * chunk, s, None))
            .reduce(|| Ok(None), best)
    };
    let first = match first {
        Ok(f) => f.expect("m > 0"),
        Err(e) => {
            eng.finish();
            return Err(e);
        }
    };
    eng.select(first.pos as usize, first.score);
    if k > 1 && m > 1 {
        // Pass 2 (skipped at lambda = 1, where scores are the relevances).
        if lambda == 1.0 {
            eng.keys_from_rel();
        } else {
            eng.full_refresh();
        }
        eng.run_lazy();
    }
    Ok(eng.finish())
}

/// The error for a row whose arithmetic is not finite, naming what is wrong with it.
pub(crate) fn bad_row(row: &[f32], g: usize) -> CoreError {
    match row.iter().position(|x| !x.is_finite()) {
        Some(i) => CoreError::invalid(
            "embeddings",
            format!(
                "row {g} has a non-finite value at column {i} ({}); NaN and inf are not allowed",
                row[i]
            ),
        ),
        None => CoreError::invalid(
            "embeddings",
            format!("row {g} has values too large for float32 arithmetic (its norm overflows)"),
        ),
    }
}
