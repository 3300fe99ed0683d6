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
//!   the selections it missed, so the total work never exceeds the plain incremental algorithm's.
//!   The frontier is a heap of blocks of 32 positions (keyed by their best key); a batch pops
//!   blocks until it holds enough rows to refresh (1, 2, 4, ... up to 2048 while the top stays
//!   stale: each batch is one parallel step, one task per block that refreshes its rows in place
//!   and returns the block's new best key), and a catch-up stops once the row's score is below
//!   the next block's key (its score is then still an upper bound, with the remaining dots left
//!   for later). Where the frontier turns flat (a pop brings one or two rows up to date: scores
//!   within a few hundredths at 1M episodic rows and k = 50, or clustered memories), the call
//!   hands over to a frontier of rows (a bucket queue by key, the best buckets in a heap), whose
//!   bookkeeping is per row refreshed instead of per block popped.
//! * **Sweeps.** A step whose frontier has already read a share of the rows (1/64, at most 4096)
//!   with its top still stale is finished by one streaming pass instead ([`Engine::sweep`]): the
//!   rows in order of position, each stale one whose key reaches the best exact score found so far
//!   brought up to date, the others left as they are (below the pick); then the block frontier
//!   is rebuilt from the keys, or the row frontier's heap requeued by them. Where a step must
//!   look at most rows (masked near-duplicates whose scores are bunched within a few hundredths:
//!   the sampler's scenario D), the rows come in order and in parallel instead of one frontier
//!   batch after another.
//! * **Group bounds** ([`Groups`]), for the episodes of near-duplicate frames a robot's memory is
//!   made of: rows come in groups of 32 (positions for `mmr`, set up in the refresh pass from
//!   the same read of each row; rows for a `MemoryIndex`, at build) with a centre and an angular
//!   radius `r`. By the triangle inequality on the sphere, one dot of the centre with a pick
//!   bounds the similarity of the whole group to it: `cos(t(c,p) + r) <= cos t(x,p) <=
//!   cos(max(0, t(c,p) - r))`. The lower bound settles the stale rows of a group a pick has
//!   knocked down without reading them; the upper bound skips the picks that cannot raise a
//!   row's `max sim`. Both are rigorous in float (margins in [`Groups`]), so picks are unchanged.
//!   Where a block of the frontier is one group, a refresh of the block also lowers its stale
//!   rows below the next key to their group's bound (no read): a pick knocks down its episode
//!   at once instead of one pop of the block after another, so that the block frontier stays
//!   efficient on episodic memories up to k = 50 and the hand-over (above) is left to memories
//!   without tight groups.
//!   Where they do not pay, they are not used: `mmr` sets them up only where a sample of groups
//!   shows tight ones (`groups_look_tight`), and the lazy phase drops them once they settle
//!   fewer than one in five of the rows tried (`refresh_blocks`); either only changes which rows
//!   are read.
//!
//! [`crate::index::MemoryIndex`] replaces the first pass by one over an int8 sketch (a quarter of
//! the bytes) and, for float32 storage, the second by one over an f16 copy (half), both with
//! rigorous error bounds, so that only rows the bounds cannot rule out are read in full.

use crate::error::{CoreError, Result};
use crate::kernels;
use rayon::prelude::*;
use std::cmp::Ordering;
use std::collections::BinaryHeap;
use std::sync::atomic::{AtomicU32, Ordering as AtomicOrdering};
use std::sync::Mutex;

/// Rows per rayon task in the streaming passes: enough tasks to balance the threads, each big
/// enough to amortise its scheduling (at most 2048 rows).
pub(crate) fn chunk_rows(m: usize) -> usize {
    (m / (8 * rayon::current_num_threads().max(1))).clamp(64, 2048)
}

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
    /// Starts loading row `g` into the cache (a hint, for a scattered row read soon after).
    fn prefetch_row(&self, g: usize);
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
    #[inline]
    fn prefetch_row(&self, g: usize) {
        kernels::prefetch_all(self.row(g));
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
    /// Whether the slot's score is exact after `nsel` selections (relevance exact and, unless
    /// `lambda` is 1, caught up on every selection).
    #[inline]
    pub fn is_current(&self, lambda: f32, nsel: usize) -> bool {
        self.rel_exact && (lambda == 1.0 || self.seen as usize == nsel)
    }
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

/// A row in the lazy frontier's heap: [`Entry`] plus what the row's slot knew when it was pushed
/// (the slot does not change while the row is in the heap), so that checking the top for being
/// current does not touch the slot.
#[derive(Clone, Copy, Debug)]
struct Node {
    e: Entry,
    /// `slot.seen`, or [`NOT_EXACT`] where the relevance is only a bound.
    seen: u32,
}

const NOT_EXACT: u32 = u32::MAX;

impl Node {
    /// The node of the row at position `p` with key `key` and slot `slot`.
    #[inline]
    fn new(p: usize, key: f32, cand: Option<&[u32]>, slot: &Slot) -> Node {
        Node {
            e: Entry {
                score: key,
                gidx: gidx(cand, p) as u32,
                pos: p as u32,
            },
            seen: if slot.rel_exact { slot.seen } else { NOT_EXACT },
        }
    }

    /// The node of the row at position `p`, from the engine's keys and slots.
    #[inline]
    fn of(keys: &[f32], slots: &[Slot], cand: Option<&[u32]>, p: usize) -> Node {
        Node::new(p, keys[p], cand, &slots[p])
    }

    /// [`Slot::is_current`] of the row's slot.
    #[inline]
    fn is_current(&self, lambda: f32, nsel: usize) -> bool {
        self.seen != NOT_EXACT && (lambda == 1.0 || self.seen as usize == nsel)
    }
}

impl Ord for Node {
    fn cmp(&self, other: &Self) -> Ordering {
        self.e.cmp(&other.e)
    }
}
impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl PartialEq for Node {
    fn eq(&self, other: &Self) -> bool {
        self.e == other.e
    }
}
impl Eq for Node {}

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

/// Rows per group of the group bounds (contiguous positions for `mmr`, contiguous rows for a
/// [`crate::index::MemoryIndex`]): an episode's consecutive frames fall in a few groups.
pub(crate) const GROUP: usize = 32;

/// A group whose angular radius exceeds this bounds nothing useful (clustered memories, where
/// neighbouring rows are unrelated); it is left out and costs nothing after the radius.
const MAX_RADIUS: f64 = 1.0;

/// `gamma`: a bound, relative to `|a| |b|`, on the rounding error of an f32 dot product of
/// length `dim` (any summation order: `dim * u / (1 - dim * u)` <= `(dim + 8) * eps`).
#[inline]
pub(crate) fn dot_gamma(dim: usize) -> f64 {
    (dim as f64 + 8.0) * f32::EPSILON as f64
}

/// An upper bound of the angle between two vectors from their computed cosine `cos` (a dot
/// product and two norms computed in f32 and combined in f64, within `eta` of the exact cosine).
#[inline]
pub(crate) fn angle_ub(cos: f64, eta: f64) -> f64 {
    (cos - eta).clamp(-1.0, 1.0).acos() + 1e-12
}

/// A lower bound of the computed similarity of every member of a group of angular radius `r`
/// (`cs` = `(cos r, sin r)`) to a pick whose computed cosine to the group's centre is `cos_cp`
/// (see [`Groups`]): `cos(min(pi, r + t))` for `t = acos(cos_cp - eta_a)`, expanded as
/// `cos r cos t - sin r sin t` (no `acos` or `cos` per pick; the f64 rounding of the expansion,
/// a few 1e-16, is inside the 3e-12 margin, which also covers the `acos` margin of `angle_ub`).
#[inline]
pub(crate) fn member_sim_lb(cos_cp: f64, cs: (f64, f64), eta_a: f64, eta_s: f64) -> f32 {
    let (cos_r, sin_r) = cs;
    let x = (cos_cp - eta_a).clamp(-1.0, 1.0);
    // r + acos(x) >= pi exactly when x <= cos(pi - r) = -cos r.
    let l = if x <= -cos_r {
        -1.0
    } else {
        x * cos_r - (1.0 - x * x).max(0.0).sqrt() * sin_r
    };
    crate::index::down(l - 3e-12 - eta_s)
}

/// An upper bound of the computed similarity of every member of a group of angular radius `r`
/// (`cs` = `(cos r, sin r)`) to a pick whose computed cosine to the group's centre is `cos_cp`:
/// `cos(max(0, a - r))` for `a = acos(cos_cp + eta_a)`, i.e. 1 where `a <= r` and else
/// `cos a cos r + sin a sin r`, plus the margins (as for [`member_sim_lb`]).
#[inline]
pub(crate) fn member_sim_ub(cos_cp: f64, cs: (f64, f64), eta_a: f64, eta_s: f64) -> f32 {
    let (cos_r, sin_r) = cs;
    let y = (cos_cp + eta_a).clamp(-1.0, 1.0);
    let u = if y >= cos_r {
        1.0
    } else {
        y * cos_r + (1.0 - y * y).max(0.0).sqrt() * sin_r
    };
    crate::index::up(u + 3e-12 + eta_s)
}

/// Group bounds (triangle inequality on the sphere).
///
/// For unit directions, angles obey `t(x, p) <= t(x, c) + t(c, p)`, so every row `x` of a group
/// with centre `c` and angular radius `r >= t(x, c)` has `cos t(x, p) >= cos(min(pi, r + t(c, p)))`.
/// One dot product of the centre with a pick therefore bounds from below the similarity of the
/// whole group to it; a row's score with that bound in place of its unseen similarities is an
/// upper bound of its true score (the score falls as `max sim` grows), so a stale row whose bound
/// falls below its key is pushed back with the bound, without reading it. Float: the cosines
/// `t` is taken from are computed (f32 dots, f64 norms) within `eta_a = 4 gamma` of the exact
/// ones; the engine's own similarities are within `eta_s = 4 gamma + 3 beta` of the exact cosine
/// (`beta` bounds how far a stored row's norm is from 1: `gamma` for f32 rows, 2^-10 for f16), so
/// the bound used is `cos(r + t) - eta_s`, rounded down, with margins for f64's `acos`/`cos`.
pub(crate) struct Groups {
    /// Groups are by row id (`gidx / GROUP`) instead of by position (`p / GROUP`).
    pub by_row: bool,
    /// Per group: its centre's row id, `1 / |centre|` and angular radius (radians, an upper
    /// bound; above [`MAX_RADIUS`] or NaN: no bound).
    pub centre: Vec<u32>,
    pub inv_c: Vec<f64>,
    pub radius: Vec<f32>,
    /// Per group, `(cos r, sin r)` of its radius (NaN where the radius is, and then unused).
    pub cos_sin: Vec<(f64, f64)>,
    /// Per group, kept up to date lazily: how many picks `lb` covers, and (f32 bits) a lower
    /// bound of every member's computed similarity to each of them. Atomics: two blocks being
    /// refreshed in parallel may share a row group (a masked index); both then compute and store
    /// the same values.
    pub seen: Vec<AtomicU32>,
    pub lb: Vec<AtomicU32>,
    /// Per pick (the first [`MAX_SKIP_PICKS`]), per group (f32 bits): an upper bound of every
    /// member's computed similarity to the pick (+inf until the group catches up on it).
    pub ub: Vec<Vec<AtomicU32>>,
    pub eta_a: f64,
    pub eta_s: f64,
}

impl Groups {
    /// Groups with the given centres and radii, no pick seen yet.
    pub fn new(
        by_row: bool,
        centre: Vec<u32>,
        inv_c: Vec<f64>,
        radius: Vec<f32>,
        dim: usize,
        beta: f64,
    ) -> Self {
        let g = dot_gamma(dim);
        let n = centre.len();
        Groups {
            by_row,
            centre,
            inv_c,
            cos_sin: radius
                .iter()
                .map(|&r| {
                    let (sin, cos) = (r as f64).sin_cos();
                    (cos, sin)
                })
                .collect(),
            radius,
            seen: (0..n).map(|_| AtomicU32::new(0)).collect(),
            lb: (0..n)
                .map(|_| AtomicU32::new(f32::NEG_INFINITY.to_bits()))
                .collect(),
            ub: Vec::new(),
            eta_a: 4.0 * g,
            eta_s: 4.0 * g + 3.0 * beta,
        }
    }

    /// Makes room for the bounds of pick `j` (as it is selected).
    pub fn add_pick(&mut self, j: usize) {
        let inf = f32::INFINITY.to_bits();
        while self.ub.len() <= j.min(MAX_SKIP_PICKS - 1) {
            let fresh = (0..self.radius.len())
                .map(|_| AtomicU32::new(inf))
                .collect();
            self.ub.push(fresh);
        }
    }

    /// Whether pick `j`'s similarity to every member of group `gi` is at most `m`.
    #[inline]
    pub fn skips(&self, gi: usize, j: usize, m: f32) -> bool {
        j < self.ub.len() && f32::from_bits(self.ub[j][gi].load(AtomicOrdering::Relaxed)) <= m
    }
}

/// Picks with per-group similarity upper bounds (they cost 4 bytes per group each).
pub(crate) const MAX_SKIP_PICKS: usize = 256;

/// Never skips (see `refresh_slot`).
#[inline]
fn no_skip(_: usize, _: f32) -> bool {
    false
}

/// An upper bound of the current score of a row (row id `g`, position `p`, state `slot`) from
/// its group's bound (see [`Groups`]), bringing the group's bound up to date with the picks
/// first; `None` where the group has no useful bound.
#[allow(clippy::too_many_arguments)]
#[inline]
fn group_ub<R: Rows>(
    gr: &Groups,
    rows: &R,
    sel_vecs: &[Vec<f32>],
    sel_inv: &[f64],
    lambda: f32,
    g: usize,
    p: usize,
    slot: &Slot,
) -> Option<f32> {
    let gi = if gr.by_row { g } else { p } / GROUP;
    let r = gr.radius[gi] as f64;
    if r.is_nan() || r > MAX_RADIUS {
        return None;
    }
    let nsel = sel_vecs.len();
    let seen = gr.seen[gi].load(AtomicOrdering::Relaxed) as usize;
    let mut lb = f32::from_bits(gr.lb[gi].load(AtomicOrdering::Relaxed));
    if seen < nsel {
        let c = gr.centre[gi] as usize;
        let cs = gr.cos_sin[gi];
        for j in seen..nsel {
            let cos = rows.dot_row(c, &sel_vecs[j]) as f64 * gr.inv_c[gi] * sel_inv[j];
            lb = lb.max(member_sim_lb(cos, cs, gr.eta_a, gr.eta_s));
            if let Some(ub) = gr.ub.get(j) {
                ub[gi].store(
                    member_sim_ub(cos, cs, gr.eta_a, gr.eta_s).to_bits(),
                    AtomicOrdering::Relaxed,
                );
            }
        }
        gr.lb[gi].store(lb.to_bits(), AtomicOrdering::Relaxed);
        gr.seen[gi].store(nsel as u32, AtomicOrdering::Relaxed);
    }
    Some(score(lambda, slot.rel, slot.maxsim.max(lb), nsel))
}

/// Per-call buffers, pooled: for a memory of millions of rows, fresh allocations would cost page
/// faults on every call. Each holds ~24 bytes per candidate row.
#[derive(Default)]
pub(crate) struct Scratch {
    pub slots: Vec<Slot>,
    pub inv_norm: Vec<f32>,
    pub keys: Vec<f32>,
    /// The row frontier's bucket lists ([`Frontier`]), empty between calls.
    lists: Vec<Vec<u32>>,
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
    /// `1 / |sel_vecs[j]|` (f64 from an f32 squared norm), for the group bounds.
    pub sel_inv: Vec<f64>,
    /// Group bounds, where the caller set them up (cosine, lambda < 1) and until they are
    /// dropped as not paying (see `refresh_blocks`).
    pub groups: Option<Groups>,
    /// Rows the lazy phase tried a group bound on.
    group_tries: usize,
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

/// Brings one slot up to date with the selections so far and returns its score: exact when the
/// slot is caught up on all of them, which it always is unless its score falls below `stop`
/// first. Then the slot keeps the selections it has seen (`seen`, a prefix) and the score
/// returned is an upper bound (its max similarity can only grow), as a lazy key needs: the
/// remaining dot products are left for when (if ever) the slot is back at the top.
/// `skip(j, m)` true promises that the similarity to selection `j` is at most `m`.
#[inline]
#[allow(clippy::too_many_arguments)]
fn refresh_slot<R: Rows, S: Fn(usize, f32) -> bool>(
    rows: &R,
    g: usize,
    inv: f32,
    q: &[f32],
    lambda: f32,
    sel_vecs: &[Vec<f32>],
    slot: &mut Slot,
    stop: f32,
    skip: S,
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
        // Two missed selections per read of the row, each dot exactly as `dot_row` computes it;
        // a selection that `skip` shows cannot raise `maxsim` is not computed (the max is the
        // same without it).
        let nsel = sel_vecs.len();
        let mut pending: Option<usize> = None;
        for j in seen..nsel {
            if skip(j, slot.maxsim) {
                continue;
            }
            let Some(a) = pending.take() else {
                pending = Some(j);
                continue;
            };
            let (x, y) = rows.dot_row_pair(g, &sel_vecs[a], &sel_vecs[j]);
            let s = (x * inv).max(y * inv);
            if s > slot.maxsim {
                slot.maxsim = s;
            }
            if j + 1 < nsel {
                let ub = score(lambda, slot.rel, slot.maxsim, nsel);
                if ub < stop {
                    slot.seen = (j + 1) as u32;
                    return ub;
                }
            }
        }
        if let Some(a) = pending {
            let s = rows.dot_row(g, &sel_vecs[a]) * inv;
            if s > slot.maxsim {
                slot.maxsim = s;
            }
        }
        slot.seen = nsel as u32;
    }
    score(lambda, slot.rel, slot.maxsim, sel_vecs.len())
}

/// `1 / |row|` of position `p` where the engine keeps inverse norms (`mmr` under cosine), else 1.
#[inline]
fn inv_at(inv_norm: &[f32], p: usize) -> f32 {
    if inv_norm.is_empty() {
        1.0
    } else {
        inv_norm[p]
    }
}

/// [`refresh_slot`] caught up on every selection (no stop, no skip): the exact score.
#[inline]
fn refresh_exact<R: Rows>(
    rows: &R,
    g: usize,
    inv: f32,
    q: &[f32],
    lambda: f32,
    sel_vecs: &[Vec<f32>],
    slot: &mut Slot,
) -> f32 {
    let stop = f32::NEG_INFINITY;
    refresh_slot(rows, g, inv, q, lambda, sel_vecs, slot, stop, no_skip)
}

/// What a lazy refresh of one row needs besides the row's own slot and key (borrowed from the
/// [`Engine`] apart from its slots and keys, which the refresh tasks split between them).
struct Refresher<'e, R: Rows> {
    rows: &'e R,
    q: &'e [f32],
    lambda: f32,
    cand: Option<&'e [u32]>,
    sel_vecs: &'e [Vec<f32>],
    sel_inv: &'e [f64],
    groups: Option<&'e Groups>,
    inv_norm: &'e [f32],
}

/// What one lazy refresh of a row did (bits): read the row, tried its group's bound, settled the
/// row by that bound (without a read).
const READ: u8 = 1;
const TRIED: u8 = 2;
const SETTLED: u8 = 4;

/// Adds a refresh's [`READ`] / [`TRIED`] / [`SETTLED`] bits to counts of each.
#[inline]
fn tally(n: &mut [usize; 3], how: u8) {
    n[0] += (how & READ != 0) as usize;
    n[1] += (how & TRIED != 0) as usize;
    n[2] += (how & SETTLED != 0) as usize;
}

impl<R: Rows> Refresher<'_, R> {
    /// Brings the stale row at position `p` up to date: by its group's bound where that brings
    /// it below `next` (the best key left in the frontier), else exactly, stopping short once
    /// below `next` (such a row cannot be picked before the row holding `next` is looked at; see
    /// `refresh_slot`). `key` gets the new score (exact or an upper bound).
    #[inline]
    fn refresh(&self, p: usize, slot: &mut Slot, key: &mut f32, next: f32) -> u8 {
        match self.settle(p, slot, key, next) {
            Ok(how) => how,
            Err(how) => how | self.read(p, slot, key, next),
        }
    }

    /// The part of [`Refresher::refresh`] that reads no more than the row's slot and group:
    /// `Ok(how)` where the group's bound settles the row, `Err(how)` where the row itself is to
    /// be read ([`Refresher::read`]; `key` may have been lowered to the group's bound).
    #[inline]
    fn settle(
        &self,
        p: usize,
        slot: &Slot,
        key: &mut f32,
        next: f32,
    ) -> std::result::Result<u8, u8> {
        let Some(ub) = self.group_bound(p, slot) else {
            return Err(0);
        };
        if ub < *key {
            *key = ub;
            if ub < next {
                return Ok(TRIED | SETTLED);
            }
        }
        Err(TRIED)
    }

    /// [`group_ub`] of the row at position `p` (its group brought up to date with the picks
    /// first); `None` without groups or where the row's group has no useful bound.
    #[inline]
    fn group_bound(&self, p: usize, slot: &Slot) -> Option<f32> {
        let gr = self.groups?;
        let (rows, lambda, g) = (self.rows, self.lambda, gidx(self.cand, p));
        group_ub(gr, rows, self.sel_vecs, self.sel_inv, lambda, g, p, slot)
    }

    /// The rest of [`Refresher::refresh`]: reads the row (the similarities its group's bounds
    /// cannot rule out) and returns [`READ`].
    #[inline]
    fn read(&self, p: usize, slot: &mut Slot, key: &mut f32, next: f32) -> u8 {
        let (rows, lambda, g) = (self.rows, self.lambda, gidx(self.cand, p));
        let (q, sel_vecs) = (self.q, self.sel_vecs);
        let inv = inv_at(self.inv_norm, p);
        *key = match self.groups {
            Some(gr) => {
                let gi = if gr.by_row { g } else { p } / GROUP;
                let skip = |j: usize, m: f32| gr.skips(gi, j, m);
                refresh_slot(rows, g, inv, q, lambda, sel_vecs, slot, next, skip)
            }
            None => refresh_slot(rows, g, inv, q, lambda, sel_vecs, slot, next, no_skip),
        };
        READ
    }

    /// Lowers the key of the stale row at position `p` to its group's bound where that is below
    /// it (no read of the row); whether it fell.
    #[inline]
    fn lower(&self, p: usize, slot: &Slot, key: &mut f32) -> bool {
        match self.group_bound(p, slot) {
            Some(ub) if ub < *key => {
                *key = ub;
                true
            }
            _ => false,
        }
    }

    /// Starts loading the row at position `p` (to be [`Refresher::read`] a few rows later).
    #[inline]
    fn prefetch(&self, p: usize) {
        self.rows.prefetch_row(gidx(self.cand, p));
    }
}

/// The [`Refresher`] of an [`Engine`]: borrows its fields one by one (not the engine as a whole),
/// so that its slots and keys stay free for the refresh tasks to split.
macro_rules! refresher {
    ($eng:expr) => {
        Refresher {
            rows: $eng.rows,
            q: $eng.q,
            lambda: $eng.lambda,
            cand: $eng.cand,
            sel_vecs: &$eng.sel_vecs,
            sel_inv: &$eng.sel_inv,
            groups: $eng.groups.as_ref(),
            inv_norm: &$eng.sc.inv_norm,
        }
    };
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
            sel_inv: Vec::new(),
            groups: None,
            group_tries: 0,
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
        inv_at(&self.sc.inv_norm, p)
    }

    /// Counts a lazy refresh step's rows (`n`: rows read, tried and settled, see [`tally`]),
    /// and drops the group bounds for the rest of the call where they settle few of the rows
    /// they are tried on (memories whose neighbouring rows are alike but not alike enough, see
    /// [`GROUP_TRIAL`]): they only decide which rows are read, never a score.
    fn count(&mut self, n: [usize; 3]) {
        self.stats.lazy_evals += n[0];
        self.group_tries += n[1];
        self.stats.group_settled += n[2];
        if self.groups.is_some()
            && self.group_tries >= GROUP_TRIAL
            && self.stats.group_settled * GROUP_MIN_SETTLED < self.group_tries
        {
            self.groups = None;
            self.stats.groups_dropped = true;
        }
    }

    /// Whether a step that has read `reads` rows on the frontier, its top still stale, is
    /// better finished by a sweep (see [`SWEEP_SHARE`]).
    #[inline]
    fn sweep_due(&self, reads: usize) -> bool {
        reads > (self.sc.keys.len() / SWEEP_SHARE).min(SWEEP_READS)
    }

    #[inline]
    fn is_current(&self, p: usize) -> bool {
        self.sc.slots[p].is_current(self.lambda, self.sel_vecs.len())
    }

    /// Sets up group bounds (after the picks so far).
    pub fn set_groups(&mut self, mut groups: Groups) {
        if let Some(j) = self.sel_vecs.len().checked_sub(1) {
            groups.add_pick(j);
        }
        self.groups = Some(groups);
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
            if let Some(gr) = self.groups.as_mut() {
                gr.add_pick(self.sel_vecs.len());
            }
            let sq = kernels::dot(&v, &v) as f64;
            self.sel_inv
                .push(if sq > 0.0 { 1.0 / sq.sqrt() } else { 0.0 });
            self.sel_vecs.push(v);
        } else {
            // Similarities are never needed at lambda = 1; keep the count right.
            self.sel_vecs.push(Vec::new());
            self.sel_inv.push(0.0);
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
                    let s = refresh_exact(rows, g, inv_at(inv_norm, p), q, lambda, sel_vecs, slot);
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
                    let inv = inv_at(inv_norm, p);
                    *key = refresh_exact(rows, gidx(cand, p), inv, q, lambda, sel_vecs, slot);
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

    /// The best unselected position of block `b` (positions `b * BLOCK ..`) by key, ties to the
    /// lowest row id, as a frontier entry.
    fn block_best(&self, b: usize) -> Option<Entry> {
        block_best(&self.sc.keys, self.cand, b)
    }

    /// How many rows of block `b` a refresh against `next` would touch (see `refresh_blocks`).
    fn stale_at_or_above(&self, b: usize, next: f32) -> usize {
        let end = ((b + 1) * BLOCK).min(self.sc.keys.len());
        (b * BLOCK..end)
            .filter(|&p| {
                let key = self.sc.keys[p];
                key >= next && key != f32::NEG_INFINITY && !self.is_current(p)
            })
            .count()
    }

    /// Lazy greedy selection from the current keys until `k` picks or no candidates remain.
    ///
    /// The frontier is a max-heap of blocks of [`BLOCK`] positions, each keyed by its best key
    /// (a small heap: m / 32 entries). A block at the top whose best row is current holds the
    /// exact argmax, which is selected. Otherwise the top blocks are popped until their rows
    /// whose keys reach the next block's key number a batch (doubling while the top stays stale,
    /// up to [`MAX_BATCH_ROWS`]), and those rows are brought up to date in parallel: first by
    /// their group's bound (no read of the row), then, if still at or above it, exactly
    /// (stopping short once below it); the blocks go back in with their new best keys.
    ///
    /// Where the frontier turns flat (a window of [`HANDOVER_POPS`] pops brought fewer than
    /// [`HANDOVER_ROWS_PER_POP`] rows each up to date, rows whose keys a block's group bound
    /// lowered included: see [`Engine::refresh_blocks`]), the rest of the call runs on the row
    /// frontier ([`Engine::run_lazy_rows`]), from the same keys and slots. On either frontier, a
    /// step that has read more rows than [`Engine::sweep_due`] allows, its top still stale, is
    /// finished by a sweep ([`Engine::sweep`]); the block frontier is then rebuilt, the row
    /// frontier requeued ([`Frontier::requeue`]: rebuilding it cost ~4 ms a sweep at 1M rows,
    /// its histogram and first tiers scanning every key again).
    pub fn run_lazy(&mut self) {
        let mut heap = self.block_heap();
        let mut batch: Vec<usize> = Vec::new();
        let mut want = 1usize;
        // Blocks popped and rows they brought up to date (read or settled), for the hand-over.
        let (mut popped, mut refreshed) = (0usize, 0usize);
        // Rows read in this step and the best exact score found, for the sweep.
        let (mut step_rows, mut step_low) = (0usize, f32::NEG_INFINITY);
        while self.out.indices.len() < self.k {
            batch.clear();
            let mut pick = None;
            // Rows of the popped blocks at or above the next key (counted against the key
            // after each pop: an undercount, as the next key only falls).
            let mut rows = 0usize;
            while rows < want && batch.len() < MAX_BATCH_BLOCKS {
                let Some(&top) = heap.peek() else {
                    break;
                };
                if self.is_current(top.pos as usize) {
                    if batch.is_empty() {
                        pick = Some(top);
                    }
                    break;
                }
                heap.pop();
                let b = top.pos as usize / BLOCK;
                batch.push(b);
                let next = heap.peek().map_or(f32::NEG_INFINITY, |e| e.score);
                rows += self.stale_at_or_above(b, next);
            }
            if let Some(top) = pick {
                heap.pop();
                let p = top.pos as usize;
                self.select(p, top.score);
                heap.extend(self.block_best(p / BLOCK));
                (want, step_rows, step_low) = (1, 0, f32::NEG_INFINITY);
                continue;
            }
            if batch.is_empty() {
                break;
            }
            if self.sweep_due(step_rows) {
                let Some(top) = self.sweep(step_low) else {
                    break;
                };
                self.select(top.pos as usize, top.score);
                heap = self.block_heap();
                (want, step_rows, step_low) = (1, 0, f32::NEG_INFINITY);
                continue;
            }
            let next = heap.peek().map_or(f32::NEG_INFINITY, |e| e.score);
            let st = self.stats;
            let fresh = self.refresh_blocks(&mut batch, next);
            for e in &fresh {
                if self.is_current(e.pos as usize) {
                    step_low = step_low.max(e.score);
                }
            }
            heap.extend(fresh);
            let reads = self.stats.lazy_evals - st.lazy_evals;
            popped += batch.len();
            let settled = self.stats.group_settled - st.group_settled;
            refreshed += reads + settled + self.stats.group_lowered - st.group_lowered;
            step_rows += reads;
            if popped >= HANDOVER_POPS {
                if refreshed < HANDOVER_ROWS_PER_POP * popped {
                    // A flat frontier: hand the rest of the call to the row frontier.
                    drop(heap);
                    self.stats.row_frontier = true;
                    return self.run_lazy_rows();
                }
                (popped, refreshed) = (0, 0);
            }
            want = (want * 2).min(MAX_BATCH_ROWS);
        }
    }

    /// The block frontier of the current keys: each block's best entry, in a max-heap.
    fn block_heap(&self) -> BinaryHeap<Entry> {
        let nb = self.sc.keys.len().div_ceil(BLOCK);
        let (keys, cand) = (&self.sc.keys, self.cand);
        let blocks: Vec<Entry> = (0..nb)
            .into_par_iter()
            .filter_map(|b| block_best(keys, cand, b))
            .collect();
        BinaryHeap::from(blocks)
    }

    /// Brings the rows of `blocks` (distinct block numbers) whose keys reach `next` (the best
    /// key left in the frontier) up to date: by their group's bound where it brings them below
    /// their key, else exactly, stopping short once below `next` (such a row cannot be picked
    /// before that block is looked at; see `refresh_slot`). Keys get the new scores (exact or
    /// upper bounds); returns the blocks' new frontier entries ([`Engine::block_best`]).
    ///
    /// Where each block is one group (groups by position, or by row id with every row a
    /// candidate), the block's other stale rows get their group's bound as well (no read: the
    /// group is brought up to date with the picks once for the block anyway). On 1M episodic rows
    /// at k = 50 a pick's episode then falls in one pop of each of its blocks instead of one pop
    /// per row or two: the block frontier no longer turns flat, and the per-row bookkeeping of
    /// the row frontier (~1M bucket-list moves and ~950k rows settled one at a time, ~80 ms of
    /// a ~300 ms lazy phase on the calling thread) is not needed (benches/results/
    /// mmr_lowering_18j.txt).
    ///
    /// Each block is one parallel task that works on its own slots and keys in place and ends
    /// with its best key: no serial copy of the stale rows out and back, no serial scan of the
    /// blocks for their best keys afterwards (on the masked near-duplicates of scenario D these
    /// took ~7 ms of a ~32 ms call).
    ///
    /// Where the group bounds settle few of the rows they are tried on (memories whose
    /// neighbouring rows are alike but not alike enough, see [`GROUP_TRIAL`]), they are dropped
    /// for the rest of the call: they only decide which rows are read, never a score.
    fn refresh_blocks(&mut self, blocks: &mut [usize], next: f32) -> Vec<Entry> {
        let m = self.sc.keys.len();
        // Disjoint mutable views of the blocks, in order of position.
        blocks.sort_unstable();
        let mut tasks: Vec<(usize, &mut [Slot], &mut [f32])> = Vec::with_capacity(blocks.len());
        let (mut slots, mut keys) = (&mut self.sc.slots[..], &mut self.sc.keys[..]);
        let mut start = 0;
        for &b in blocks.iter() {
            let (lo, hi) = (b * BLOCK, ((b + 1) * BLOCK).min(m));
            let (s, k) = (std::mem::take(&mut slots), std::mem::take(&mut keys));
            let (blk_s, rest_s) = s[lo - start..].split_at_mut(hi - lo);
            let (blk_k, rest_k) = k[lo - start..].split_at_mut(hi - lo);
            tasks.push((lo, blk_s, blk_k));
            (slots, keys, start) = (rest_s, rest_k, hi);
        }
        let (lambda, cand, nsel) = (self.lambda, self.cand, self.sel_vecs.len());
        let refresher = refresher!(self);
        // Per block: its rows' counts (see `tally`) and its best entry.
        type Out = ([usize; 3], usize, Option<Entry>);
        // Rows below `next` get their group's bound too where the block is one group.
        let lower = self
            .groups
            .as_ref()
            .is_some_and(|g| !g.by_row || cand.is_none());
        let block = |(lo, slots, keys): &mut (usize, &mut [Slot], &mut [f32])| -> Out {
            let mut n = [0usize; 3];
            let mut lowered = 0usize;
            for (o, (slot, key)) in slots.iter_mut().zip(keys.iter_mut()).enumerate() {
                if *key == f32::NEG_INFINITY || slot.is_current(lambda, nsel) {
                    continue;
                }
                if *key >= next {
                    tally(&mut n, refresher.refresh(*lo + o, slot, key, next));
                } else if lower {
                    lowered += refresher.lower(*lo + o, slot, key) as usize;
                }
            }
            (n, lowered, best_entry(keys, *lo, cand))
        };
        let out: Vec<Out> = if tasks.len() < 2 {
            tasks.iter_mut().map(block).collect()
        } else {
            tasks.par_iter_mut().with_min_len(1).map(block).collect()
        };
        let mut bests = Vec::with_capacity(out.len());
        let mut total = [0usize; 3];
        let mut lowered = 0usize;
        for (n, l, best) in out {
            total.iter_mut().zip(n).for_each(|(t, c)| *t += c);
            lowered += l;
            bests.extend(best);
        }
        self.count(total);
        self.stats.group_lowered += lowered;
        bests
    }

    /// [`Engine::run_lazy`] on a frontier of rows instead of blocks, for flat frontiers.
    ///
    /// The frontier is a bucket queue of rows by key (see [`Frontier`]): rows sit in fine buckets
    /// (a relative key resolution of 2^-9); the rows of the best buckets, down to `cur`, are in
    /// a max-heap (ties to the lowest row id), every other row's key is below bucket `cur`. The
    /// heap's top, when current, is therefore the exact argmax, which is selected. Otherwise
    /// stale rows are popped from the top (the next bucket joins the heap when it runs out), a
    /// batch at a time (1, 2, 4, ... up to [`MAX_BATCH_ROWS`] while the top stays stale), and
    /// brought up to date in parallel ([`Engine::refresh_rows`]); each goes back into the heap
    /// or, once its key has fallen below bucket `cur`, into its own bucket's list. Rows join in
    /// tiers (the best keys first, from a coarse histogram), so a call that needs a few thousand
    /// rows never touches the others again. Each row refreshed costs a heap pop and push
    /// (~60-80 ns on the calling thread), where a block pop costs a scan of 32 keys and slots
    /// whether one row or thirty are brought up to date: on the block frontier, 1M episodic rows
    /// at k = 50 popped each block ~27 times (~1.6 rows per pop), 200k rows ~5 times (~14 rows
    /// per pop, cheaper than here).
    fn run_lazy_rows(&mut self) {
        let lists = std::mem::take(&mut self.sc.lists);
        let mut fr = Frontier::new(&self.sc.keys, &self.sc.slots, self.cand, lists);
        let mut want = 1usize;
        let mut batch: Vec<u32> = Vec::new();
        let mut fresh: Vec<Node> = Vec::new();
        let (mut step_rows, mut step_low) = (0usize, f32::NEG_INFINITY);
        'picks: while self.out.indices.len() < self.k {
            if fr.heap.is_empty() && !fr.next_bucket(&self.sc.keys, &self.sc.slots, self.cand) {
                break 'picks;
            }
            batch.clear();
            let mut pick = None;
            while batch.len() < want {
                let Some(&top) = fr.heap.peek() else {
                    // The next bucket joins the heap, or the batch where it fits (the batch may
                    // span buckets).
                    let (lambda, nsel) = (self.lambda, self.sel_vecs.len());
                    let room = want - batch.len();
                    let direct = Some((&mut batch, room, lambda, nsel));
                    let (keys, slots) = (&self.sc.keys, &self.sc.slots);
                    if fr.next_bucket_into(keys, slots, self.cand, direct) {
                        continue;
                    }
                    break;
                };
                if top.is_current(self.lambda, self.sel_vecs.len()) {
                    if batch.is_empty() {
                        pick = Some(top.e);
                    }
                    break;
                }
                fr.heap.pop();
                batch.push(top.e.pos);
            }
            if let Some(top) = pick {
                fr.heap.pop();
                self.select(top.pos as usize, top.score);
                (want, step_rows, step_low) = (1, 0, f32::NEG_INFINITY);
                continue;
            }
            if self.sweep_due(step_rows) {
                self.stats.row_sweeps += 1;
                let Some(top) = self.sweep(step_low) else {
                    break 'picks;
                };
                self.select(top.pos as usize, top.score);
                fr.requeue(&self.sc.keys, &self.sc.slots, self.cand, &batch);
                (want, step_rows, step_low) = (1, 0, f32::NEG_INFINITY);
                continue;
            }
            // The best key left: the heap's top, else at most the bucket's floor.
            let next = match fr.heap.peek() {
                Some(n) => n.e.score,
                None if fr.flat => f32::NEG_INFINITY,
                None => bucket_floor(fr.cur),
            };
            let before = self.stats.lazy_evals;
            self.refresh_rows(&mut batch, next, &mut fresh);
            step_rows += self.stats.lazy_evals - before;
            for node in &fresh {
                if node.is_current(self.lambda, self.sel_vecs.len()) {
                    step_low = step_low.max(node.e.score);
                }
            }
            for &node in &fresh {
                if fr.flat || bucket_of(node.e.score) >= fr.cur {
                    fr.heap.push(node);
                } else {
                    fr.push(node.e.pos, node.e.score);
                }
            }
            want = (want * 2).min(MAX_BATCH_ROWS);
        }
        self.sc.lists = fr.finish();
    }

    /// One streaming pass that settles the current step where the lazy frontier would refresh a
    /// large share of the rows one batch at a time: every unselected row is visited in order of
    /// position; a stale row whose key reaches the best exact score found so far (a lower bound
    /// on this step's pick) is brought up to date against it ([`Refresher::refresh`], group
    /// bounds included), others are left stale (their keys are below the pick's score). Returns
    /// the exact argmax (ties to the lowest row id): every row left stale ends with its key below
    /// the best exact score. Keys change in bulk (they only fall), so the caller brings its
    /// frontier up to date.
    ///
    /// A row that its group's bound does not settle is read [`READ_AHEAD`] rows later, its row
    /// prefetched meanwhile (unless the bar has passed its key by then: it stays stale, below the
    /// pick), so that the scattered reads overlap instead of waiting on memory one at a time.
    fn sweep(&mut self, lower: f32) -> Option<Entry> {
        let lower = &AtomicU32::new(key_ord(lower));
        let (lambda, cand, nsel) = (self.lambda, self.cand, self.sel_vecs.len());
        let per_task = chunk_rows(self.sc.slots.len());
        let refresher = refresher!(self);
        type Out = (Option<Entry>, [usize; 3]);
        let (best, n) = self
            .sc
            .slots
            .par_chunks_mut(per_task)
            .zip(self.sc.keys.par_chunks_mut(per_task))
            .enumerate()
            .map(|(c, (slots, keys))| -> Out {
                let mut best: Option<Entry> = None;
                let mut n = [0usize; 3];
                let mut low = f32::NEG_INFINITY;
                // Offsets of rows to be read.
                let mut ahead = ReadAhead::<usize>::default();
                // An exact score at position `p`: raises the bar (shared with the other tasks)
                // and is the best so far where it is.
                let take = |key: f32, p: usize, low: &mut f32, best: &mut Option<Entry>| {
                    if key > *low {
                        *low = key;
                        lower.fetch_max(key_ord(key), AtomicOrdering::Relaxed);
                    }
                    *best = (*best).max(Some(Entry {
                        score: key,
                        gidx: gidx(cand, p) as u32,
                        pos: p as u32,
                    }));
                };
                // Reads the row at offset `o` unless the bar rose past its key meanwhile (it then
                // stays stale, below the best exact score), and takes its score where exact.
                let read = |slot: &mut Slot,
                            key: &mut f32,
                            o: usize,
                            low: &mut f32,
                            best: &mut Option<Entry>,
                            n: &mut [usize; 3]| {
                    let p = c * per_task + o;
                    if *key < *low {
                        return;
                    }
                    n[0] += 1;
                    refresher.read(p, slot, key, *low);
                    if slot.is_current(lambda, nsel) {
                        take(*key, p, low, best);
                    }
                };
                let len = keys.len();
                for o in 0..len {
                    if o % SWEEP_SYNC == 0 {
                        low = low.max(ord_key(lower.load(AtomicOrdering::Relaxed)));
                    }
                    let (key, slot) = (keys[o], &slots[o]);
                    // Below the best exact score: not this step's pick, current or not (the
                    // slot is not touched).
                    if key < low || key == f32::NEG_INFINITY || slot.selected {
                        continue;
                    }
                    let p = c * per_task + o;
                    if slot.is_current(lambda, nsel) {
                        take(key, p, &mut low, &mut best);
                        continue;
                    }
                    match refresher.settle(p, &slots[o], &mut keys[o], low) {
                        Ok(how) => tally(&mut n, how),
                        Err(how) => {
                            tally(&mut n, how);
                            refresher.prefetch(p);
                            if let Some(a) = ahead.push(o) {
                                read(&mut slots[a], &mut keys[a], a, &mut low, &mut best, &mut n);
                            }
                        }
                    }
                }
                while let Some(a) = ahead.pop() {
                    read(&mut slots[a], &mut keys[a], a, &mut low, &mut best, &mut n);
                }
                (best, n)
            })
            .reduce(
                || (None, [0; 3]),
                |a, b| {
                    (
                        a.0.max(b.0),
                        [a.1[0] + b.1[0], a.1[1] + b.1[1], a.1[2] + b.1[2]],
                    )
                },
            );
        self.count(n);
        self.stats.sweeps += 1;
        best
    }

    /// Brings the rows at positions `batch` (distinct, stale, unselected) up to date
    /// ([`Refresher::refresh`], against `next`, the best key left in the frontier), in parallel
    /// where there are enough of them; `out` gets their new frontier nodes. Sorts `batch`.
    fn refresh_rows(&mut self, batch: &mut [u32], next: f32, out: &mut Vec<Node>) {
        batch.sort_unstable();
        let refresher = refresher!(self);
        let cand = self.cand;
        // One run of the batch's rows (in order of position): each is settled by its group's
        // bound or queued for a read, its row prefetched [`READ_AHEAD`] rows before the read.
        let run = |views: &mut [(usize, &mut Slot, &mut f32)], done: &mut Vec<(Node, u8)>| {
            let mut ahead = ReadAhead::<(usize, u8)>::default();
            let read = |view: &mut (usize, &mut Slot, &mut f32), how: u8| -> (Node, u8) {
                let (p, slot, key) = view;
                let how = how | refresher.read(*p, slot, key, next);
                (Node::new(*p, **key, cand, slot), how)
            };
            for i in 0..views.len() {
                let (p, slot, key) = &mut views[i];
                match refresher.settle(*p, slot, key, next) {
                    Ok(how) => done.push((Node::new(*p, **key, cand, slot), how)),
                    Err(how) => {
                        refresher.prefetch(*p);
                        if let Some((j, h)) = ahead.push((i, how)) {
                            done.push(read(&mut views[j], h));
                        }
                    }
                }
            }
            while let Some((j, h)) = ahead.pop() {
                done.push(read(&mut views[j], h));
            }
        };
        let mut views = disjoint_mut(&mut self.sc.slots, &mut self.sc.keys, batch);
        let mut done: Vec<(Node, u8)> = Vec::with_capacity(views.len());
        if views.len() < PAR_ROWS {
            run(&mut views, &mut done);
        } else {
            let per = (PAR_ROWS / 2).max(views.len().div_ceil(4 * rayon::current_num_threads()));
            let parts: Vec<Vec<(Node, u8)>> = views
                .par_chunks_mut(per)
                .map(|v| {
                    let mut d = Vec::with_capacity(v.len());
                    run(v, &mut d);
                    d
                })
                .collect();
            parts.into_iter().for_each(|d| done.extend(d));
        }
        let mut n = [0usize; 3];
        out.clear();
        for (node, how) in done {
            tally(&mut n, how);
            out.push(node);
        }
        self.count(n);
    }
}

/// The lazy phase's batches grow to this many rows to refresh (each batch is one parallel
/// step). On the masked near-duplicate memory of `benches/memory_bench.py` (scenario D), 2048
/// halves the parallel steps of 512 (~60 instead of ~120 per call) for the same rows read.
const MAX_BATCH_ROWS: usize = 2048;

/// ... and to at most this many blocks (the rows of a block at or above the next key are
/// counted as its blocks are popped).
const MAX_BATCH_BLOCKS: usize = 1024;

/// Group bounds are judged after this many tries (rows whose group has a bound) in the lazy
/// phase, and dropped for the rest of the call if they settled fewer than one try in
/// [`GROUP_MIN_SETTLED`]: a try costs atomics and, per group and new pick, a dot of its centre,
/// so a bound that rarely saves a read costs more than it saves.
const GROUP_TRIAL: usize = 4096;
const GROUP_MIN_SETTLED: usize = 5;

/// Positions per block of the lazy frontier.
pub(crate) const BLOCK: usize = 32;

/// The block frontier hands over to the row frontier ([`Engine::run_lazy_rows`]) when a window
/// of [`HANDOVER_POPS`] block pops brought fewer than [`HANDOVER_ROWS_PER_POP`] rows each up to
/// date (read, settled, or lowered by their block's group bound). Measured windows (k = 50,
/// `mmr`, benches/results/mmr_row_frontier_18g.txt, before the lowering): 200k episodic rows
/// 8-17 rows per pop (no hand-over); 1M episodic rows, walk step 0.03: 9.8, 5.1, 3.2, 2.9
/// (hand-over at pick 13, the call ~34 % faster), step 0.01: from 16 down to 2.8 (pick 21,
/// within the noise: best of 6 calls 1.14x, median 1.0x); clustered memories ~1.0 (pick 9,
/// ~26 % faster). With the lowering, the 1M episodic calls no longer hand over; clustered ones
/// (no groups set up) still do.
const HANDOVER_POPS: usize = 4096;
const HANDOVER_ROWS_PER_POP: usize = 3;

/// A step (the search for one pick) whose frontier has read more than one row in
/// [`SWEEP_SHARE`] of the candidates, or more than [`SWEEP_READS`] rows, its top still stale, is
/// settled by one streaming sweep ([`Engine::sweep`]) instead. A lazy read costs a scattered
/// row and the frontier's bookkeeping (~250 ns on the masked near-duplicates of scenario D at
/// 75k rows, up to ~1-2 us with group catch-ups at 1M rows), a sweep one look at every key
/// (~1 ns each) plus a streaming read of the rows it cannot rule out; the share is for memories
/// whose scratch stays in cache, the cap for those whose lazy reads miss it. Measured (`mmr`,
/// k = 10 and 50, benches/results/mmr_sweep_18h.txt): scenario D 75k rows, k = 10, ~2x faster
/// at shares 64-256 than without sweeps (less at 8); 200k episodic rows, k = 50, unchanged at
/// 64, ~10 % slower at 128-256; 1M episodic rows, k = 50, ~10-30 % faster at 128-256.
const SWEEP_SHARE: usize = 64;
const SWEEP_READS: usize = 4096;
/// How many rows ahead of its reads a sweep or a batch of the row frontier prefetches the rows
/// it is to read (a stand-alone loop over 1M x 768 f32 rows, 2 threads, six dots a row: one row
/// in three in order 235 -> 200 ns a row, in random order 422 -> 310 ns, flat from 4 to 8).
const READ_AHEAD: usize = 4;
/// The rows a loop is to read next, [`READ_AHEAD`] at most, oldest first: each is prefetched
/// as it joins and read as it leaves, so that the reads overlap their waits on memory.
#[derive(Default)]
struct ReadAhead<T: Copy + Default> {
    q: [T; READ_AHEAD],
    head: usize,
    len: usize,
}

impl<T: Copy + Default> ReadAhead<T> {
    /// Queues `x`; the oldest entry where the queue was full.
    #[inline]
    fn push(&mut self, x: T) -> Option<T> {
        if self.len == READ_AHEAD {
            let old = std::mem::replace(&mut self.q[self.head], x);
            self.head = (self.head + 1) % READ_AHEAD;
            Some(old)
        } else {
            self.q[(self.head + self.len) % READ_AHEAD] = x;
            self.len += 1;
            None
        }
    }

    /// The oldest entry, taken out.
    #[inline]
    fn pop(&mut self) -> Option<T> {
        (self.len > 0).then(|| {
            let x = self.q[self.head];
            self.head = (self.head + 1) % READ_AHEAD;
            self.len -= 1;
            x
        })
    }
}

/// Rows between two reads of the sweep's shared lower bound.
const SWEEP_SYNC: usize = 64;

/// See [`Engine::block_best`].
fn block_best(keys: &[f32], cand: Option<&[u32]>, b: usize) -> Option<Entry> {
    let end = ((b + 1) * BLOCK).min(keys.len());
    best_entry(&keys[b * BLOCK..end], b * BLOCK, cand)
}

/// The frontier entry of the best key in `keys` (positions `lo..`), none where all are taken.
///
/// Two plain loops over the keys' order-preserving bits (the first one vectorises): the best
/// key, then the lowest row id holding it.
fn best_entry(keys: &[f32], lo: usize, cand: Option<&[u32]>) -> Option<Entry> {
    let top = keys.iter().map(|&k| key_ord(k)).max()?;
    if top == key_ord(f32::NEG_INFINITY) {
        return None;
    }
    let score = ord_key(top);
    let mut at = keys.iter().enumerate().filter(|(_, &k)| key_ord(k) == top);
    let (o, _) = at.next().expect("the best key is in the keys");
    let o = match cand {
        // Positions follow row ids on the `mmr` path: the first is the lowest.
        None => o,
        Some(c) => std::iter::once(o)
            .chain(at.map(|(o, _)| o))
            .min_by_key(|&o| c[lo + o])
            .expect("one position at least"),
    };
    let p = lo + o;
    Some(Entry {
        score,
        gidx: gidx(cand, p) as u32,
        pos: p as u32,
    })
}

/// Mutable views of the slots and keys at `pos` (sorted, distinct), with their positions.
fn disjoint_mut<'s>(
    mut slots: &'s mut [Slot],
    mut keys: &'s mut [f32],
    pos: &[u32],
) -> Vec<(usize, &'s mut Slot, &'s mut f32)> {
    let mut out = Vec::with_capacity(pos.len());
    let mut start = 0usize;
    for &p in pos {
        let p = p as usize;
        let (s, k) = (std::mem::take(&mut slots), std::mem::take(&mut keys));
        let (slot, rest_s) = s[p - start..].split_first_mut().expect("position in range");
        let (key, rest_k) = k[p - start..].split_first_mut().expect("position in range");
        out.push((p, slot, key));
        (slots, keys, start) = (rest_s, rest_k, p + 1);
    }
    out
}

/// A batch of fewer rows than this is refreshed on the calling thread.
const PAR_ROWS: usize = 32;

/// A key's bucket is its order-preserving bits without the low [`BUCKET_SHIFT`]: buckets of
/// 2^9 floats per binade (a relative width of 2^-9).
const BUCKET_SHIFT: u32 = 14;
const NBUCKETS: usize = 1 << (32 - BUCKET_SHIFT);
/// Tiers are cut on a coarser histogram of the same bits (relative width 2^-3).
const TIER_SHIFT: u32 = 20;
const NTIER_BINS: usize = 1 << (32 - TIER_SHIFT);
/// The first tier holds at least this many rows; each next one eight times more.
const FIRST_TIER: usize = 4096;

/// `f32` -> `u32`, larger keys to larger values (-0.0 just below 0.0).
#[inline]
fn key_ord(k: f32) -> u32 {
    let b = k.to_bits();
    if b & 0x8000_0000 != 0 {
        !b
    } else {
        b | 0x8000_0000
    }
}

/// The inverse of [`key_ord`].
#[inline]
fn ord_key(o: u32) -> f32 {
    f32::from_bits(if o & 0x8000_0000 != 0 {
        o & 0x7fff_ffff
    } else {
        !o
    })
}

#[inline]
fn bucket_of(k: f32) -> usize {
    (key_ord(k) >> BUCKET_SHIFT) as usize
}

/// The smallest key of bucket `b` (-inf where that is not a number: the bucket of -inf).
#[inline]
fn bucket_floor(b: usize) -> f32 {
    let k = ord_key((b as u32) << BUCKET_SHIFT);
    if k.is_nan() {
        f32::NEG_INFINITY
    } else {
        k
    }
}

/// The lazy phase's frontier: a bucket queue of the candidate rows by key.
///
/// Keys only fall (a refresh lowers a stale upper bound or keeps it), so `cur` only moves down,
/// scanned once per call. The rows of buckets `cur` and above are in `heap` (by key, ties to the
/// lowest row id), the others in `lists` by bucket (a sweep may lower the key of a row waiting in
/// a list, or pick it: it moves on, or is dropped, when that list is drained). Rows join in tiers
/// of the coarse histogram `hist`, best keys first: rows of tier bins below `tier_lo` have not
/// joined yet (their keys, unchanged since the histogram or lowered by a sweep, are all below the
/// tier's floor bucket).
struct Frontier {
    lists: Vec<Vec<u32>>,
    /// Buckets that may hold rows (to empty them at the end).
    touched: Vec<u32>,
    heap: BinaryHeap<Node>,
    cur: usize,
    hist: Vec<usize>,
    tier_lo: usize,
    /// Few rows: all of them in `heap`, no buckets.
    flat: bool,
    /// Per position, whether it has joined (a row that joined and fell is not added again).
    joined: Vec<u64>,
}

/// How far ahead a bucket list's drain prefetches the keys and slots of its rows (scattered
/// over 20 MB of scratch at 1M rows: a miss each without it).
const LIST_AHEAD: usize = 8;

/// Up to this many candidate rows, the frontier is one heap of them all.
const FLAT_ROWS: usize = 2 * FIRST_TIER;

impl Frontier {
    /// The histogram of the candidate rows' keys (`lists`: the pooled bucket lists, all empty).
    fn new(keys: &[f32], slots: &[Slot], cand: Option<&[u32]>, mut lists: Vec<Vec<u32>>) -> Self {
        if keys.len() <= FLAT_ROWS {
            let heap = keys
                .iter()
                .zip(slots)
                .enumerate()
                .filter(|(_, (&k, s))| !s.selected && k != f32::NEG_INFINITY)
                .map(|(p, _)| Node::of(keys, slots, cand, p))
                .collect::<Vec<_>>();
            return Frontier {
                lists,
                touched: Vec::new(),
                heap: BinaryHeap::from(heap),
                cur: 0,
                hist: Vec::new(),
                tier_lo: 0,
                flat: true,
                joined: Vec::new(),
            };
        }
        if lists.len() != NBUCKETS {
            lists = (0..NBUCKETS).map(|_| Vec::new()).collect();
        }
        let hist = keys
            .par_chunks(1 << 14)
            .zip(slots.par_chunks(1 << 14))
            .fold(
                || vec![0usize; NTIER_BINS],
                |mut h, (ks, ss)| {
                    for (&k, s) in ks.iter().zip(ss) {
                        if !s.selected && k != f32::NEG_INFINITY {
                            h[(key_ord(k) >> TIER_SHIFT) as usize] += 1;
                        }
                    }
                    h
                },
            )
            .reduce(
                || vec![0usize; NTIER_BINS],
                |mut a, b| {
                    a.iter_mut().zip(&b).for_each(|(x, y)| *x += y);
                    a
                },
            );
        Frontier {
            lists,
            touched: Vec::new(),
            heap: BinaryHeap::new(),
            cur: NBUCKETS,
            hist,
            tier_lo: NTIER_BINS,
            flat: false,
            joined: vec![0u64; keys.len().div_ceil(64)],
        }
    }

    /// Empties the bucket lists (keeping their allocations) and hands them back for the pool.
    fn finish(mut self) -> Vec<Vec<u32>> {
        for &b in &self.touched {
            self.lists[b as usize].clear();
        }
        self.lists
    }

    /// After a sweep (keys lowered in bulk, one row picked): the rows of the heap and `popped`
    /// (rows taken from it for a batch) go back by their current keys, into the heap where
    /// their bucket is `cur` or above, else into their bucket's list. Rows waiting in a list keep
    /// their place: their keys only fell, so they are still below `cur`, and they move on to
    /// their own bucket when theirs is reached ([`Frontier::next_bucket_into`]).
    fn requeue(&mut self, keys: &[f32], slots: &[Slot], cand: Option<&[u32]>, popped: &[u32]) {
        let heap = std::mem::take(&mut self.heap).into_vec();
        for p in heap.iter().map(|n| n.e.pos).chain(popped.iter().copied()) {
            let (k, s) = (keys[p as usize], &slots[p as usize]);
            if s.selected {
                continue;
            }
            if self.flat || bucket_of(k) >= self.cur {
                self.heap.push(Node::of(keys, slots, cand, p as usize));
            } else {
                self.push(p, k);
            }
        }
    }

    /// Puts row `p` (key `key`) into its bucket's list.
    #[inline]
    fn push(&mut self, p: u32, key: f32) {
        let b = bucket_of(key);
        if self.lists[b].is_empty() {
            self.touched.push(b as u32);
        }
        self.lists[b].push(p);
    }

    /// Adds the next tier (at least `want` rows, whole bins) to the lists; false if none is left.
    fn add_tier(&mut self, keys: &[f32], slots: &[Slot], want: usize) -> bool {
        let hi = self.tier_lo;
        let mut lo = hi;
        let mut count = 0usize;
        while lo > 0 && count < want {
            lo -= 1;
            count += self.hist[lo];
        }
        while lo > 0 && self.hist[lo - 1] == 0 {
            lo -= 1;
        }
        if count == 0 {
            self.tier_lo = 0;
            return false;
        }
        self.tier_lo = lo;
        let (lo, hi) = (lo as u32, hi as u32);
        let joined = &self.joined;
        let rows: Vec<u32> = keys
            .par_iter()
            .zip(slots.par_iter())
            .enumerate()
            .filter_map(|(p, (&k, s))| {
                let t = key_ord(k) >> TIER_SHIFT;
                let new = joined[p / 64] & (1 << (p % 64)) == 0;
                (new && t >= lo && t < hi && !s.selected && k != f32::NEG_INFINITY)
                    .then_some(p as u32)
            })
            .collect();
        for p in rows {
            self.joined[p as usize / 64] |= 1 << (p % 64);
            self.push(p, keys[p as usize]);
        }
        true
    }

    /// Moves `cur` down to the next non-empty bucket (adding tiers as needed) and heaps its rows;
    /// false when no candidate row is left.
    fn next_bucket(&mut self, keys: &[f32], slots: &[Slot], cand: Option<&[u32]>) -> bool {
        self.next_bucket_into(keys, slots, cand, None)
    }

    /// [`Frontier::next_bucket`]; with `direct` = `(batch, room, lambda, nsel)`, a bucket of at
    /// most `room` rows sends its stale rows straight into `batch` (they would be popped into it
    /// next: the heap is empty when this is called), saving their heap push and pop; its
    /// current rows go to the heap.
    fn next_bucket_into(
        &mut self,
        keys: &[f32],
        slots: &[Slot],
        cand: Option<&[u32]>,
        mut direct: Option<(&mut Vec<u32>, usize, f32, usize)>,
    ) -> bool {
        if self.flat {
            return false;
        }
        loop {
            // Buckets at or above the tier's floor hold every row whose key reaches it.
            let floor = self.tier_lo << (TIER_SHIFT - BUCKET_SHIFT);
            while self.cur > floor && self.lists[self.cur - 1].is_empty() {
                self.cur -= 1;
            }
            if self.cur > floor {
                self.cur -= 1;
                let cur = self.cur;
                let mut rows = std::mem::take(&mut self.lists[cur]);
                let to_batch = direct.as_ref().is_some_and(|d| rows.len() <= d.1);
                for (i, &p) in rows.iter().enumerate() {
                    if let Some(&a) = rows.get(i + LIST_AHEAD) {
                        kernels::prefetch(&keys[a as usize]);
                        kernels::prefetch(&slots[a as usize]);
                    }
                    let (k, s) = (keys[p as usize], &slots[p as usize]);
                    if s.selected {
                        // Picked by a sweep while it waited here.
                        continue;
                    }
                    if bucket_of(k) < cur {
                        // Lowered by a sweep while it waited here: on to its own bucket.
                        self.push(p, k);
                        continue;
                    }
                    let node = Node::of(keys, slots, cand, p as usize);
                    match direct.as_mut() {
                        Some((batch, _, lambda, nsel))
                            if to_batch && !node.is_current(*lambda, *nsel) =>
                        {
                            batch.push(p)
                        }
                        _ => self.heap.push(node),
                    }
                }
                rows.clear();
                self.lists[cur] = rows;
                return true;
            }
            let added = if self.tier_lo == NTIER_BINS {
                0
            } else {
                self.hist[self.tier_lo..].iter().sum()
            };
            let want = (8 * added).max(FIRST_TIER);
            if self.tier_lo == 0 || !self.add_tier(keys, slots, want) {
                return false;
            }
        }
    }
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
    /// Stale rows that their group's bound kept below the frontier without a read.
    pub group_settled: usize,
    /// Stale rows below the frontier's next key whose keys their group's bound lowered as their
    /// block was refreshed (no read: see [`Engine::refresh_blocks`]).
    pub group_lowered: usize,
    /// Whether the group bounds were dropped during the lazy phase as settling too few rows.
    pub groups_dropped: bool,
    /// Whether the lazy phase handed over from the block frontier to the row frontier.
    pub row_frontier: bool,
    /// Steps settled by a streaming sweep ([`Engine::sweep`]) instead of the frontier ...
    pub sweeps: usize,
    /// ... of them after the hand-over to the row frontier.
    pub row_sweeps: usize,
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
        } else if cosine {
            refresh_with_groups(&mut eng, rows);
        } else {
            eng.full_refresh();
        }
        eng.run_lazy();
    }
    Ok(eng.finish())
}

/// Pass 2 of `mmr` under cosine (one pick so far), fused with the group set-up: each row is read
/// once for its similarity to the pick and its cosine to its group's centre (the middle position
/// of its [`GROUP`] positions), which gives the group's angular radius (see [`Groups`]).
///
/// Where a sample of the groups shows that few are tight ([`groups_look_tight`]), the bounds
/// could not settle rows and would only cost their centre dots: plain pass 2, no groups.
fn refresh_with_groups(eng: &mut Engine<'_, F32Rows<'_>>, rows: &F32Rows<'_>) {
    let (cand, lambda) = (eng.cand, eng.lambda);
    let m = eng.sc.slots.len();
    let ngroups = m.div_ceil(GROUP);
    let centre: Vec<u32> = (0..ngroups)
        .map(|gi| gidx(cand, (gi * GROUP + GROUP / 2).min(m - 1)) as u32)
        .collect();
    if !groups_look_tight(rows, cand, &eng.sc.inv_norm, &centre) {
        eng.full_refresh();
        return;
    }
    let mut inv_c = vec![0f64; ngroups];
    let mut radius = vec![0f32; ngroups];
    let eta_a = 4.0 * dot_gamma(eng.dim);
    let pick = &eng.sel_vecs[0];
    let inv_norm = &eng.sc.inv_norm;
    let per_task = chunk_rows(m).div_ceil(GROUP) * GROUP;
    eng.sc
        .slots
        .par_chunks_mut(per_task)
        .zip(eng.sc.keys.par_chunks_mut(per_task))
        .zip(inv_c.par_chunks_mut(per_task / GROUP))
        .zip(radius.par_chunks_mut(per_task / GROUP))
        .enumerate()
        .for_each(|(t, (((slots, keys), inv_c), radius))| {
            let groups = slots.chunks_mut(GROUP).zip(keys.chunks_mut(GROUP));
            for (o, ((slots, keys), (ic, rad))) in groups
                .zip(inv_c.iter_mut().zip(radius.iter_mut()))
                .enumerate()
            {
                let gi = t * per_task / GROUP + o;
                let c = rows.row(centre[gi] as usize);
                let icg = 1.0 / (kernels::dot(c, c) as f64).sqrt();
                *ic = icg;
                // The radius is `angle_ub` of the smallest cosine (it falls as the cosine grows):
                // one `acos` per group.
                let mut cmin = f64::INFINITY;
                for (j, (slot, key)) in slots.iter_mut().zip(keys.iter_mut()).enumerate() {
                    if slot.selected {
                        continue;
                    }
                    let p = gi * GROUP + j;
                    let inv = inv_norm[p];
                    // `kernels::dot2` rounds the first dot exactly as `refresh_slot`'s `dot`.
                    let (s, dc) = kernels::dot2(rows.row(gidx(cand, p)), pick, c);
                    let s = s * inv;
                    if s > slot.maxsim {
                        slot.maxsim = s;
                    }
                    slot.seen = 1;
                    *key = score(lambda, slot.rel, slot.maxsim, 1);
                    cmin = cmin.min(dc as f64 * inv as f64 * icg);
                }
                *rad = if cmin.is_finite() {
                    crate::index::up(angle_ub(cmin, eta_a))
                } else {
                    0.0
                };
            }
        });
    eng.stats.full_passes += 1;
    eng.set_groups(Groups::new(
        false,
        centre,
        inv_c,
        radius,
        eng.dim,
        dot_gamma(eng.dim),
    ));
}

/// Groups sampled by [`groups_look_tight`].
const SAMPLE_GROUPS: usize = 32;

/// A group angular radius (radians) up to which the bounds settle rows on the memories measured
/// (episodes of drifting frames: 0.03-0.09; near-duplicates stored in random order, as in
/// `benches/memory_bench.py`: 0.30 and up, where they settle few rows and save no reads).
const TIGHT_RADIUS: f64 = 0.25;

/// Whether at least a quarter of [`SAMPLE_GROUPS`] groups spread over the positions have an
/// angular radius of at most [`TIGHT_RADIUS`] (an estimate: it only decides whether the group
/// bounds are set up, which changes which rows are read, never a score). Costs one dot per row of
/// the sample (~1/100 of a pass at 100k rows).
fn groups_look_tight(
    rows: &F32Rows<'_>,
    cand: Option<&[u32]>,
    inv_norm: &[f32],
    centre: &[u32],
) -> bool {
    let (m, ng) = (inv_norm.len(), centre.len());
    let ns = SAMPLE_GROUPS.min(ng);
    let tight = (0..ns)
        .filter(|&s| {
            // The golden-ratio sequence: spread out, and in step with no period of the layout
            // (evenly spaced groups can fall on every episode boundary).
            let gi = (((s + 1) as f64 * 0.618_033_988_749_895).fract() * ng as f64) as usize;
            let c = rows.row(centre[gi] as usize);
            let icg = 1.0 / (kernels::dot(c, c) as f64).sqrt();
            let cmin = (gi * GROUP..((gi + 1) * GROUP).min(m))
                .map(|p| kernels::dot(rows.row(gidx(cand, p)), c) as f64 * inv_norm[p] as f64 * icg)
                .fold(1.0, f64::min);
            cmin.clamp(-1.0, 1.0).acos() <= TIGHT_RADIUS
        })
        .count();
    4 * tight >= ns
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

#[cfg(test)]
mod tests {
    use super::*;

    /// xorshift noise in [-0.5, 0.5).
    fn noise(seed: u64) -> impl FnMut() -> f32 {
        let mut st = seed.wrapping_mul(0x9E3779B97F4A7C15) | 1;
        move || {
            st ^= st << 13;
            st ^= st >> 7;
            st ^= st << 17;
            (st >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        }
    }

    /// Bucket keys: `key_ord` follows the floats' total order (-0.0 just below 0.0), `ord_key`
    /// inverts it, and a bucket's floor is its smallest key, so a key below a bucket's floor is
    /// in a lower bucket.
    #[test]
    fn bucket_keys_follow_the_float_order() {
        let mut next = noise(11);
        let mut keys: Vec<f32> = vec![
            f32::NEG_INFINITY,
            f32::MIN,
            -1.0,
            -f32::MIN_POSITIVE,
            -1e-45,
            -0.0,
            0.0,
            1e-45,
            f32::MIN_POSITIVE,
            1.0,
            f32::MAX,
            f32::INFINITY,
        ];
        for _ in 0..20_000 {
            let x = next();
            keys.push(x);
            keys.push(x * 1e-30);
            keys.push(x * 1e30);
        }
        keys.sort_by(f32::total_cmp);
        for w in keys.windows(2) {
            assert!(key_ord(w[0]) <= key_ord(w[1]), "{} {}", w[0], w[1]);
            let (b0, b1) = (bucket_of(w[0]), bucket_of(w[1]));
            assert!(b0 <= b1);
            if b0 < b1 {
                // In the heap's order (`total_cmp`: -0.0 below 0.0).
                assert!(w[0].total_cmp(&bucket_floor(b1)).is_lt() || w[0] == f32::NEG_INFINITY);
            }
        }
        for &k in &keys {
            assert_eq!(ord_key(key_ord(k)).to_bits(), k.to_bits());
            let b = bucket_of(k);
            assert!(b < NBUCKETS);
            let f = bucket_floor(b);
            assert!(f <= k, "{f} > {k}");
            assert_eq!(bucket_of(f), b, "{k}");
        }
    }

    /// [`member_sim_lb`] in its acos / cos form (before the expansion), as the reference.
    fn member_sim_lb_acos(cos_cp: f64, r: f64, eta_a: f64, eta_s: f64) -> f32 {
        let t = r + angle_ub(cos_cp, eta_a);
        let l = if t >= std::f64::consts::PI {
            -1.0
        } else {
            t.cos()
        };
        crate::index::down(l - 1e-12 - eta_s)
    }

    /// [`member_sim_ub`] in its acos / cos form, as the reference.
    fn member_sim_ub_acos(cos_cp: f64, r: f64, eta_a: f64, eta_s: f64) -> f32 {
        let t = (cos_cp + eta_a).clamp(-1.0, 1.0).acos() - 1e-12 - r;
        let u = if t <= 0.0 { 1.0 } else { t.cos() };
        crate::index::up(u + 1e-12 + eta_s)
    }

    /// The expanded group bounds equal the acos / cos forms to within f32 rounding (2e-7; the
    /// lower bound never more than 1e-7 above its reference, the upper never more than 1e-7
    /// below), over cosines of both signs, radii 0 to 1 and the clamps at -1 / 1.
    #[test]
    fn expanded_group_bounds_agree_with_the_trigonometric_ones() {
        let mut next = noise(5);
        let (eta_a, eta_s) = (
            4.0 * dot_gamma(768),
            4.0 * dot_gamma(768) + 3.0 * dot_gamma(768),
        );
        for i in 0..200_000 {
            let cos_cp = match i % 5 {
                0 => 1.0 - (next() as f64 + 0.5) * 1e-3,
                1 => -1.0 + (next() as f64 + 0.5) * 1e-3,
                _ => 2.0 * next() as f64,
            };
            let r = match i % 3 {
                0 => 0.0,
                _ => (next() as f64 + 0.5) * MAX_RADIUS,
            };
            let r = crate::index::up(r) as f64;
            let (sin, cos) = r.sin_cos();
            let (lb, lb_ref) = (
                member_sim_lb(cos_cp, (cos, sin), eta_a, eta_s) as f64,
                member_sim_lb_acos(cos_cp, r, eta_a, eta_s) as f64,
            );
            let (ub, ub_ref) = (
                member_sim_ub(cos_cp, (cos, sin), eta_a, eta_s) as f64,
                member_sim_ub_acos(cos_cp, r, eta_a, eta_s) as f64,
            );
            assert!(
                (lb - lb_ref).abs() <= 2e-7 && lb <= lb_ref + 1e-7,
                "{cos_cp} {r}: {lb} {lb_ref}"
            );
            assert!(
                (ub - ub_ref).abs() <= 2e-7 && ub >= ub_ref - 1e-7,
                "{cos_cp} {r}: {ub} {ub_ref}"
            );
        }
    }

    /// The group bound holds for the similarities the engine computes (`mmr`'s: raw rows, a
    /// normalised pick, times 1/|row|): tight groups (down to exact duplicates), loose ones,
    /// picks inside, near and far from the group, dimensions 1 to 1024.
    #[test]
    fn group_bound_holds_for_computed_similarities() {
        let mut next = noise(3);
        let mut checked = 0usize;
        for &dim in &[1usize, 2, 3, 17, 64, 384, 768, 1024] {
            let eta = 4.0 * dot_gamma(dim);
            for &spread in &[0.0f32, 1e-4, 1e-3, 0.01, 0.1, 1.0] {
                let base: Vec<f32> = (0..dim).map(|_| next()).collect();
                let rows: Vec<Vec<f32>> = (0..GROUP)
                    .map(|_| base.iter().map(|b| (b + spread * next()) * 3.0).collect())
                    .collect();
                let c = &rows[GROUP / 2];
                let inv_c = 1.0 / (kernels::dot(c, c) as f64).sqrt();
                let inv: Vec<f32> = rows
                    .iter()
                    .map(|x| 1.0 / kernels::dot(x, x).sqrt())
                    .collect();
                let r = rows
                    .iter()
                    .zip(&inv)
                    .map(|(x, &i)| angle_ub(kernels::dot(x, c) as f64 * i as f64 * inv_c, eta))
                    .fold(0f64, f64::max);
                for pick in 0..12 {
                    // Picks: members, perturbed members, and random vectors.
                    let raw: Vec<f32> = match pick % 3 {
                        0 => rows[pick % GROUP].clone(),
                        1 => rows[pick % GROUP]
                            .iter()
                            .map(|v| v + 0.05 * next())
                            .collect(),
                        _ => (0..dim).map(|_| next()).collect(),
                    };
                    let pi = 1.0 / kernels::dot(&raw, &raw).sqrt();
                    let p: Vec<f32> = raw.iter().map(|v| v * pi).collect();
                    let inv_p = 1.0 / (kernels::dot(&p, &p) as f64).sqrt();
                    let cos_cp = kernels::dot(c, &p) as f64 * inv_c * inv_p;
                    let lb =
                        member_sim_lb(cos_cp, (r.cos(), r.sin()), eta, eta + 3.0 * dot_gamma(dim));
                    for (x, &i) in rows.iter().zip(&inv) {
                        let sim = kernels::dot(x, &p) * i;
                        assert!(lb <= sim, "dim {dim} spread {spread}: {lb} > {sim}");
                        checked += 1;
                    }
                }
            }
        }
        assert_eq!(checked, 8 * 6 * 12 * GROUP);
    }
}
