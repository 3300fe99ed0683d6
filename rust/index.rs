//! `MemoryIndex`: a prepared copy of a memory for repeated exact MMR / top-k queries.
//!
//! The copy is normalised (under cosine) and stored as f32 or f16. Beside it sits an **int8
//! sketch**: each row quantised with its own scale, plus the exact norm of its quantisation
//! residual. By Cauchy-Schwarz, `|x.y - x^.y^| <= |x - x^| |y| + |x^| |y - y^|`, so one read of the
//! sketch (a quarter of the f32 bytes) gives every row a rigorous interval for its relevance; only
//! rows whose interval reaches the best lower bound are read in full to find the first pick. The
//! second step needs every row's similarity to that pick: an f16 index reads its (exact) f16 rows
//! once; an f32 index reads an **f16 copy** with the same kind of bounds (~1e-3 wide, tight enough
//! that only a handful of rows are read in full). The answer is exactly the one the stored rows give.

use crate::error::{CoreError, Result};
use crate::kernels;
use crate::mmr::{
    angle_ub, bad_row, check_common, check_rows, chunk_rows, dot_gamma, gidx, in_pool,
    prepare_query, score, Engine, Groups, Metric, Rows, Selection, Slot, Stats, GROUP,
};
use half::f16;
use rayon::prelude::*;

/// Storage precision of the prepared copy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DType {
    F32,
    F16,
}

impl DType {
    /// Parses `"float32"` or `"float16"`.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "float32" | "f32" => Ok(DType::F32),
            "float16" | "f16" => Ok(DType::F16),
            other => Err(CoreError::invalid(
                "dtype",
                format!("must be \"float32\" or \"float16\", got {other:?}"),
            )),
        }
    }

    /// Canonical name.
    pub fn name(self) -> &'static str {
        match self {
            DType::F32 => "float32",
            DType::F16 => "float16",
        }
    }
}

enum Store {
    F32(Vec<f32>),
    F16(Vec<f16>),
}

struct StoreRows<'a> {
    store: &'a Store,
    dim: usize,
}

impl Rows for StoreRows<'_> {
    #[inline]
    fn dot_row(&self, g: usize, v: &[f32]) -> f32 {
        let r = g * self.dim..(g + 1) * self.dim;
        match self.store {
            Store::F32(d) => kernels::dot(&d[r], v),
            Store::F16(d) => kernels::dot_f16(&d[r], v),
        }
    }
    #[inline]
    fn dot2_row(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32) {
        let r = g * self.dim..(g + 1) * self.dim;
        match self.store {
            Store::F32(d) => kernels::dot2(&d[r], x, y),
            Store::F16(d) => kernels::dot2_f16(&d[r], x, y),
        }
    }
    #[inline]
    fn dot_row_pair(&self, g: usize, x: &[f32], y: &[f32]) -> (f32, f32) {
        let r = g * self.dim..(g + 1) * self.dim;
        match self.store {
            // `kernels::dot2` rounds each dot exactly as `kernels::dot` does; the f16 pair
            // kernel does not, so f16 rows take two reads.
            Store::F32(d) => kernels::dot2(&d[r], x, y),
            Store::F16(d) => {
                let row = &d[r];
                (kernels::dot_f16(row, x), kernels::dot_f16(row, y))
            }
        }
    }
    #[inline]
    fn prefetch_row(&self, g: usize) {
        let r = g * self.dim..(g + 1) * self.dim;
        match self.store {
            Store::F32(d) => kernels::prefetch_all(&d[r]),
            Store::F16(d) => kernels::prefetch_all(&d[r]),
        }
    }
    fn decode_row(&self, g: usize, out: &mut [f32]) {
        let r = g * self.dim..(g + 1) * self.dim;
        match self.store {
            Store::F32(d) => out.copy_from_slice(&d[r]),
            Store::F16(d) => {
                for (o, x) in out.iter_mut().zip(&d[r]) {
                    *o = x.to_f32();
                }
            }
        }
    }
}

/// Per-row int8 quantisation and the error bounds that make it usable for exact search.
#[derive(Clone, Copy, Debug, Default)]
struct RowSketch {
    /// Dequantised row is `scale * codes`.
    scale: f32,
    /// Upper bound of `|x - scale * codes|`.
    resid: f32,
    /// Upper bound of `|scale * codes|`.
    qnorm: f32,
    /// Upper bound of `|x|`.
    norm: f32,
    /// Sum of the codes (for the unsigned x signed VNNI kernel).
    csum: i32,
}

/// f64 -> f32 rounded towards +inf.
#[inline]
pub(crate) fn up(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) < v {
        f.next_up()
    } else {
        f
    }
}

/// f64 -> f32 rounded towards -inf.
#[inline]
pub(crate) fn down(v: f64) -> f32 {
    let f = v as f32;
    if (f as f64) > v {
        f.next_down()
    } else {
        f
    }
}

/// Quantises `x` into `codes` (in [-127, 127]) and returns the bounds.
fn quantise(x: &[f32], codes: &mut [i8]) -> RowSketch {
    let maxabs = x.iter().fold(0f32, |m, v| m.max(v.abs()));
    if maxabs == 0.0 {
        codes.iter_mut().for_each(|c| *c = 0);
        return RowSketch::default();
    }
    let scale = maxabs / 127.0;
    let (mut resid, mut qn, mut xn) = (0f64, 0f64, 0f64);
    let mut csum = 0i32;
    for (c, &v) in codes.iter_mut().zip(x) {
        // Round half away from zero without a libm call.
        let q = ((v / scale + 0.5f32.copysign(v)) as i32).clamp(-127, 127) as f32;
        *c = q as i8;
        csum += q as i32;
        let deq = scale as f64 * q as f64;
        let r = v as f64 - deq;
        resid += r * r;
        qn += deq * deq;
        xn += v as f64 * v as f64;
    }
    // The square roots are computed in f64; a relative margin covers their rounding.
    let m = 1.0 + 1e-12;
    RowSketch {
        scale,
        resid: up(resid.sqrt() * m),
        qnorm: up(qn.sqrt() * m),
        norm: up(xn.sqrt() * m),
        csum,
    }
}

/// Bounds of a row's f16 copy (the f32 index's second-level sketch).
#[derive(Clone, Copy, Debug, Default)]
struct HalfSketch {
    /// Upper bound of `|x - f16(x)|`.
    resid: f32,
    /// Upper bound of `|f16(x)|`.
    norm: f32,
}

/// Rounds `x` into `out` and bounds the rounding. A row beyond f16's range gets an infinite
/// bound: the second step then always evaluates it exactly.
fn half_sketch(x: &[f32], out: &mut [f16]) -> HalfSketch {
    let (mut resid, mut norm) = (0f64, 0f64);
    for (h, &v) in out.iter_mut().zip(x) {
        *h = f16::from_f32(v);
        let hv = h.to_f64();
        resid += (v as f64 - hv) * (v as f64 - hv);
        norm += hv * hv;
    }
    if !(resid.is_finite() && norm.is_finite()) {
        return HalfSketch {
            resid: f32::INFINITY,
            norm: f32::INFINITY,
        };
    }
    let m = 1.0 + 1e-12;
    HalfSketch {
        resid: up(resid.sqrt() * m),
        norm: up(norm.sqrt() * m),
    }
}

/// A query's (or a picked row's) sketch.
struct QuerySketch {
    codes: Vec<i8>,
    /// `codes + 128`, the unsigned operand of the VNNI kernel.
    ucodes: Vec<u8>,
    s: RowSketch,
}

/// A prepared memory for repeated exact MMR and top-k queries.
pub struct MemoryIndex {
    n: usize,
    dim: usize,
    metric: Metric,
    dtype: DType,
    store: Store,
    codes: Vec<i8>,
    sketch: Vec<RowSketch>,
    /// f32 indexes only: an f16 copy of the rows with its bounds, read by the second pass.
    half: Option<(Vec<f16>, Vec<HalfSketch>)>,
    /// Cosine only: per group of [`GROUP`] consecutive rows, `1 / |centre|` (the centre is the
    /// group's middle row) and an upper bound of every member's angle to it (see
    /// [`crate::mmr::Groups`]); empty under `dot`.
    group_inv: Vec<f64>,
    group_radius: Vec<f32>,
}

/// Bound on the rounding error of an f32 dot product of length `dim`, relative to `|a| |b|`.
#[inline]
fn fp_slack(dim: usize) -> f64 {
    (dim as f64 + 4.0) * f32::EPSILON as f64
}

impl MemoryIndex {
    /// Prepares `n x dim` row-major `embeddings` for `metric`, stored as `dtype`.
    pub fn new(
        embeddings: &[f32],
        n: usize,
        dim: usize,
        metric: Metric,
        dtype: DType,
    ) -> Result<Self> {
        check_rows(n, dim)?;
        if embeddings.len() != n * dim {
            return Err(CoreError::invalid(
                "embeddings",
                format!("holds {} values, expected {n} x {dim}", embeddings.len()),
            ));
        }
        let mut codes = vec![0i8; n * dim];
        let mut sketch = vec![RowSketch::default(); n];
        let prep = |g: usize, out: &mut [f32]| -> Result<()> {
            let row = &embeddings[g * dim..(g + 1) * dim];
            let sq: f64 = row.iter().map(|&x| x as f64 * x as f64).sum();
            // Same rule as `mmr`: a row whose squared norm overflows float32 is refused.
            if !(sq as f32).is_finite() || row.iter().any(|x| !x.is_finite()) {
                return Err(bad_row(row, g));
            }
            match metric {
                Metric::Dot => out.copy_from_slice(row),
                Metric::Cosine => {
                    if sq == 0.0 {
                        return Err(CoreError::invalid(
                            "embeddings",
                            format!(
                                "row {g} is a zero vector: cosine similarity is undefined \
                                 (drop the row or use metric=\"dot\")"
                            ),
                        ));
                    }
                    let inv = 1.0 / sq.sqrt();
                    for (o, &x) in out.iter_mut().zip(row) {
                        *o = (x as f64 * inv) as f32;
                    }
                }
            }
            Ok(())
        };
        // One sweep per row: prepare it, round it to f16 (the store, or the f32 store's f16
        // copy), and sketch it.
        let mut half = vec![f16::ZERO; n * dim];
        let mut data = match dtype {
            DType::F32 => vec![0f32; n * dim],
            DType::F16 => Vec::new(),
        };
        let mut half_sk = vec![HalfSketch::default(); if dtype == DType::F32 { n } else { 0 }];
        let fill =
            |g: usize, x: &mut [f32], h: &mut [f16], c: &mut [i8], hs: Option<&mut HalfSketch>| {
                prep(g, x)?;
                match hs {
                    Some(hs) => *hs = half_sketch(x, h),
                    None => {
                        for (h, x) in h.iter_mut().zip(x.iter_mut()) {
                            *h = f16::from_f32(*x);
                            if !h.is_finite() {
                                return Err(CoreError::invalid(
                                    "embeddings",
                                    format!(
                                    "row {g} has a value ({x}) beyond float16's range (65504); \
                                     use dtype=\"float32\""
                                ),
                                ));
                            }
                            // The sketch describes the stored (rounded) values.
                            *x = h.to_f32();
                        }
                    }
                }
                Ok(quantise(x, c))
            };
        const ROWS: usize = 256;
        let rows = half
            .par_chunks_mut(dim * ROWS)
            .zip(codes.par_chunks_mut(dim * ROWS))
            .zip(sketch.par_chunks_mut(ROWS))
            .enumerate();
        match dtype {
            DType::F32 => rows
                .zip(data.par_chunks_mut(dim * ROWS))
                .zip(half_sk.par_chunks_mut(ROWS))
                .try_for_each(|(((c, ((h, cd), sk)), d), hs)| -> Result<()> {
                    for (o, ((((x, h), cr), s), hs)) in d
                        .chunks_mut(dim)
                        .zip(h.chunks_mut(dim))
                        .zip(cd.chunks_mut(dim))
                        .zip(sk.iter_mut())
                        .zip(hs.iter_mut())
                        .enumerate()
                    {
                        *s = fill(c * ROWS + o, x, h, cr, Some(hs))?;
                    }
                    Ok(())
                })?,
            DType::F16 => rows.try_for_each(|(c, ((h, cd), sk))| -> Result<()> {
                let mut buf = vec![0f32; dim];
                for (o, ((h, cr), s)) in h
                    .chunks_mut(dim)
                    .zip(cd.chunks_mut(dim))
                    .zip(sk.iter_mut())
                    .enumerate()
                {
                    *s = fill(c * ROWS + o, &mut buf, h, cr, None)?;
                }
                Ok(())
            })?,
        }
        let (store, half) = match dtype {
            DType::F32 => (Store::F32(data), Some((half, half_sk))),
            DType::F16 => (Store::F16(half), None),
        };
        let mut index = MemoryIndex {
            n,
            dim,
            metric,
            dtype,
            store,
            codes,
            sketch,
            half,
            group_inv: Vec::new(),
            group_radius: Vec::new(),
        };
        if metric == Metric::Cosine {
            (index.group_inv, index.group_radius) = index.group_radii();
        }
        Ok(index)
    }

    /// The centre row of group `gi`: its middle row.
    #[inline]
    fn group_centre(&self, gi: usize) -> usize {
        (gi * GROUP + GROUP / 2).min(self.n - 1)
    }

    /// Per group: `1 / |centre|` and the radius bound `max angle_ub(cos(x, centre))` over its
    /// rows, from the stored rows (cosines computed as f32 dots and norms, combined in f64).
    fn group_radii(&self) -> (Vec<f64>, Vec<f32>) {
        let rows = self.rows();
        let dim = self.dim;
        let eta_a = 4.0 * dot_gamma(dim);
        (0..self.n.div_ceil(GROUP))
            .into_par_iter()
            .map_init(
                || (vec![0f32; dim], vec![0f32; dim]),
                |(c, x), gi| {
                    rows.decode_row(self.group_centre(gi), c);
                    let sc = kernels::dot(c, c) as f64;
                    // One `acos` per group, of the smallest cosine (`angle_ub` falls as it grows).
                    let mut cmin = f64::INFINITY;
                    for g in gi * GROUP..((gi + 1) * GROUP).min(self.n) {
                        rows.decode_row(g, x);
                        let (d, sx) = kernels::dot_and_sqnorm(x, c);
                        cmin = cmin.min(d as f64 / (sx as f64 * sc).sqrt());
                    }
                    (1.0 / sc.sqrt(), up(angle_ub(cmin, eta_a)))
                },
            )
            .unzip()
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.n
    }

    /// True when the index has no rows (never: construction refuses an empty memory).
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }

    /// Row dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The metric the index was prepared for.
    pub fn metric(&self) -> Metric {
        self.metric
    }

    /// Storage precision.
    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// Bytes held (rows + sketch).
    pub fn nbytes(&self) -> usize {
        let rows = match &self.store {
            Store::F32(d) => d.len() * 4,
            Store::F16(d) => d.len() * 2,
        };
        let half = self.half.as_ref().map_or(0, |(h, hs)| {
            h.len() * 2 + hs.len() * std::mem::size_of::<HalfSketch>()
        });
        rows + half
            + self.codes.len()
            + self.sketch.len() * std::mem::size_of::<RowSketch>()
            + self.group_inv.len() * 8
            + self.group_radius.len() * 4
    }

    /// Row `g` as stored (normalised under cosine), decoded to f32.
    pub fn row(&self, g: usize) -> Vec<f32> {
        let mut v = vec![0f32; self.dim];
        self.rows().decode_row(g, &mut v);
        v
    }

    fn rows(&self) -> StoreRows<'_> {
        StoreRows {
            store: &self.store,
            dim: self.dim,
        }
    }

    #[inline]
    fn codes_of(&self, g: usize) -> &[i8] {
        &self.codes[g * self.dim..(g + 1) * self.dim]
    }

    /// Plain top-k by relevance (MMR at lambda = 1).
    pub fn search(&self, query: &[f32], k: usize, candidates: Option<&[i64]>) -> Result<Selection> {
        self.mmr(query, k, 1.0, candidates)
    }

    /// Exact greedy MMR; see [`crate::mmr::mmr`] for the definition.
    pub fn mmr(
        &self,
        query: &[f32],
        k: usize,
        lambda: f32,
        candidates: Option<&[i64]>,
    ) -> Result<Selection> {
        Ok(self.mmr_with_stats(query, k, lambda, candidates)?.0)
    }

    /// [`MemoryIndex::mmr`] plus its work counters.
    pub fn mmr_with_stats(
        &self,
        query: &[f32],
        k: usize,
        lambda: f32,
        candidates: Option<&[i64]>,
    ) -> Result<(Selection, Stats)> {
        let cand = check_common(self.n, k, lambda, candidates)?;
        let q = prepare_query(query, self.dim, self.metric)?;
        in_pool(|| self.run(&q, k, lambda, cand.as_deref()))
    }

    /// One MMR per row of the `b x dim` `queries`; queries run in parallel.
    pub fn mmr_batch(
        &self,
        queries: &[f32],
        b: usize,
        k: usize,
        lambda: f32,
    ) -> Result<Vec<Selection>> {
        if queries.len() != b * self.dim {
            return Err(CoreError::invalid(
                "queries",
                format!(
                    "holds {} values, expected {b} x {} (one query per row)",
                    queries.len(),
                    self.dim
                ),
            ));
        }
        check_common(self.n, k, lambda, None)?;
        let prepared: Vec<Vec<f32>> = queries
            .chunks(self.dim)
            .enumerate()
            .map(|(i, q)| {
                prepare_query(q, self.dim, self.metric).map_err(|e| {
                    CoreError::invalid("queries", format!("row {i}: {}", e).replace("query: ", ""))
                })
            })
            .collect::<Result<_>>()?;
        prepared
            .par_iter()
            .map(|q| self.run(q, k, lambda, None).map(|r| r.0))
            .collect()
    }

    fn query_sketch(&self, q: &[f32]) -> QuerySketch {
        let mut codes = vec![0i8; self.dim];
        let s = quantise(q, &mut codes);
        let ucodes = codes.iter().map(|&c| (c as i16 + 128) as u8).collect();
        QuerySketch { codes, ucodes, s }
    }

    /// Interval half-width for `x_g . y` from the int8 sketches.
    #[inline]
    fn bound(&self, g: usize, y: &RowSketch) -> f64 {
        let x = &self.sketch[g];
        x.resid as f64 * y.norm as f64
            + x.qnorm as f64 * y.resid as f64
            + fp_slack(self.dim) * x.norm as f64 * y.norm as f64
    }

    /// Int8-sketch estimate of `x_g . y` (`vnni` from [`kernels::has_vnni`]).
    #[inline]
    fn approx(&self, vnni: bool, g: usize, y: &QuerySketch) -> f64 {
        let x = &self.sketch[g];
        let dot =
            kernels::dot_codes_with(vnni, self.codes_of(g), &y.codes, &y.ucodes, x.csum as i64);
        x.scale as f64 * y.s.scale as f64 * dot as f64
    }

    fn run(
        &self,
        q: &[f32],
        k: usize,
        lambda: f32,
        cand: Option<&[u32]>,
    ) -> Result<(Selection, Stats)> {
        let m = cand.map_or(self.n, |c| c.len());
        if m == 0 {
            return Ok((Selection::default(), Stats::default()));
        }
        let rows = self.rows();
        let qs = self.query_sketch(q);
        let mut eng = Engine::new(&rows, self.dim, cand, q, lambda, k, m, false);

        // Pass A over the int8 sketch: an interval for every relevance.
        let vnni = kernels::has_vnni();
        let per_task = chunk_rows(m);
        let lower_best = if lambda > 0.0 {
            eng.sc
                .slots
                .par_chunks_mut(per_task)
                .enumerate()
                .map(|(c, chunk)| {
                    let mut best = f32::NEG_INFINITY;
                    for (o, slot) in chunk.iter_mut().enumerate() {
                        let g = gidx(cand, c * per_task + o);
                        let est = self.approx(vnni, g, &qs);
                        let b = self.bound(g, &qs.s);
                        *slot = Slot::bound(up(est + b));
                        best = best.max(score(lambda, down(est - b), 0.0, 0));
                    }
                    best
                })
                .reduce(|| f32::NEG_INFINITY, f32::max)
        } else {
            0.0
        };

        // Step 1: only rows whose upper bound reaches the best lower bound can win.
        let (p1, s1) = if lambda > 0.0 {
            eng.refresh_where(|_, s, _| score(lambda, s.rel, 0.0, 0) >= lower_best)
                .0
                .expect("the row holding the best lower bound qualifies")
        } else {
            // Every first-step score is 0: the lowest row id wins.
            let p = (0..m).min_by_key(|&p| gidx(cand, p)).expect("m > 0");
            (p, 0.0)
        };
        eng.select(p1, s1);

        if k > 1 && m > 1 {
            if lambda == 1.0 {
                // Top-k: the sketch's upper bounds order the lazy exact evaluations.
                eng.keys_from_rel();
            } else {
                if !self.group_radius.is_empty() {
                    let centre = (0..self.group_radius.len())
                        .map(|gi| self.group_centre(gi) as u32)
                        .collect();
                    // How far a stored row's norm may be from 1: f32 rounding of the
                    // normalised row, and for f16 rows also the f16 rounding (2^-11 relative).
                    let beta = match self.dtype {
                        DType::F32 => dot_gamma(self.dim),
                        DType::F16 => 2f64.powi(-10),
                    };
                    eng.set_groups(Groups::new(
                        true,
                        centre,
                        self.group_inv.clone(),
                        self.group_radius.clone(),
                        self.dim,
                        beta,
                    ));
                }
                match &self.half {
                    Some(half) => self.second_step_half(&mut eng, half, p1),
                    // f16 storage: one exact pass over it costs no more than a sketch would.
                    None => eng.full_refresh(),
                }
            }
            eng.run_lazy();
        }
        Ok(eng.finish())
    }

    /// Step 2 on an f32 index: one pass over the f16 copy bounds every step-2 score (relevance
    /// and similarity to the first pick `p1`) to within ~1e-3; rows whose upper bound reaches the
    /// best lower bound are evaluated exactly, the others keep their bound as a lazy key. When the
    /// bounds cannot separate the rows (over an eighth are contenders), one exact pass is cheaper.
    fn second_step_half(
        &self,
        eng: &mut Engine<'_, StoreRows<'_>>,
        half: &(Vec<f16>, Vec<HalfSketch>),
        p1: usize,
    ) {
        let (h, hs) = half;
        let (cand, lambda, q, dim) = (eng.cand, eng.lambda, eng.q, self.dim);
        let g1 = gidx(cand, p1);
        let c_half: Vec<f32> = h[g1 * dim..(g1 + 1) * dim]
            .iter()
            .map(|x| x.to_f32())
            .collect();
        let c_hs = hs[g1];
        let c_norm = self.sketch[g1].norm as f64;
        let q_norm = q.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt() * (1.0 + 1e-12);
        let slack = fp_slack(dim);
        let chunk = chunk_rows(eng.sc.slots.len());
        let lower_best = eng
            .sc
            .keys
            .par_chunks_mut(chunk)
            .zip(eng.sc.slots.par_chunks(chunk))
            .enumerate()
            .map(|(c, (ks, ss))| {
                let mut best = f32::NEG_INFINITY;
                for (o, (key, s)) in ks.iter_mut().zip(ss).enumerate() {
                    if s.selected {
                        continue;
                    }
                    let g = gidx(cand, c * chunk + o);
                    if !hs[g].resid.is_finite() || !c_hs.resid.is_finite() {
                        // No f16 bound for this pair: always evaluate it exactly.
                        *key = f32::INFINITY;
                        continue;
                    }
                    let row = &h[g * dim..(g + 1) * dim];
                    let (xr, xh, xn) = (
                        hs[g].resid as f64,
                        hs[g].norm as f64,
                        self.sketch[g].norm as f64,
                    );
                    let (rel_lb, rel_ub) = if s.rel_exact {
                        (s.rel, s.rel)
                    } else {
                        // |x.q - fl(h.q)| <= |x - h| |q| + slack |h| |q|, plus the exact dot's own
                        // rounding, slack |x| |q|.
                        let est = kernels::dot_f16(row, q) as f64;
                        let b = xr * q_norm + slack * (xh + xn) * q_norm;
                        (down(est - b), up(est + b).min(s.rel))
                    };
                    let est = kernels::dot_f16(row, &c_half) as f64;
                    let b = xr * c_norm
                        + xh * c_hs.resid as f64
                        + slack * (xh * c_hs.norm as f64 + xn * c_norm);
                    *key = score(lambda, rel_ub, down(est - b), 1);
                    best = best.max(score(lambda, rel_lb, up(est + b), 1));
                }
                best
            })
            .reduce(|| f32::NEG_INFINITY, f32::max);
        let contenders = eng.sc.keys.par_iter().filter(|&&k| k >= lower_best).count();
        if contenders > eng.sc.slots.len() / 8 {
            eng.full_refresh();
        } else {
            eng.refresh_where(|_, _, key| key >= lower_best);
        }
    }
}

impl std::fmt::Debug for MemoryIndex {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "MemoryIndex(rows={}, dim={}, metric={}, dtype={})",
            self.n,
            self.dim,
            self.metric.name(),
            self.dtype.name()
        )
    }
}
