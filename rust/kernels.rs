//! Dot-product kernels: AVX2+FMA (+F16C) when the CPU has them, portable code otherwise.
//!
//! The retrieval passes are memory-bound, so the kernels only have to keep up with the
//! memory bus; they use several independent accumulators so the sums vectorise.

use half::f16;

const LANES: usize = 8;

/// `sum(a[i] * b[i])` over the shorter of the two slices.
#[inline]
pub fn dot(a: &[f32], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        // SAFETY: the CPU supports the features the function is compiled for.
        return unsafe { x86::dot512(a, b) };
    }
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx2_fma() {
        // SAFETY: the CPU supports the features the function is compiled for.
        return unsafe { x86::dot(a, b) };
    }
    portable::dot(a, b)
}

/// `(sum(a[i] * q[i]), sum(a[i]^2))` in one read of `a`.
#[inline]
pub fn dot_and_sqnorm(a: &[f32], q: &[f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        // SAFETY: as above.
        // `a` doubles as the second vector: its loads hit L1.
        return unsafe { x86::dot2_512(a, q, a) };
    }
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx2_fma() {
        // SAFETY: as above.
        return unsafe { x86::dot_and_sqnorm(a, q) };
    }
    portable::dot_and_sqnorm(a, q)
}

/// `(dot(a, x), dot(a, y))` in one read of `a`, each rounded exactly as [`dot`] rounds it (the
/// lazy MMR refresh relies on this to stay bit-identical).
#[inline]
pub fn dot2(a: &[f32], x: &[f32], y: &[f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        // SAFETY: as above.
        return unsafe { x86::dot2_512(a, x, y) };
    }
    (dot(a, x), dot(a, y))
}

/// `(dot(a, x), dot(a, y))` for a half-precision row, in one read of `a`.
#[inline]
pub fn dot2_f16(a: &[f16], x: &[f32], y: &[f32]) -> (f32, f32) {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        // SAFETY: as above.
        return unsafe { x86::dot2_f16_512(a, x, y) };
    }
    (dot_f16(a, x), dot_f16(a, y))
}

/// Dot product of a half-precision row with a single-precision vector, in f32.
#[inline]
pub fn dot_f16(a: &[f16], b: &[f32]) -> f32 {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx512() {
        // SAFETY: as above.
        return unsafe { x86::dot_f16_512(a, b) };
    }
    #[cfg(target_arch = "x86_64")]
    if x86::has_f16c() {
        // SAFETY: as above.
        return unsafe { x86::dot_f16(a, b) };
    }
    portable::dot_f16(a, b)
}

/// Exact integer dot product of two int8 code vectors (codes in [-127, 127]).
#[inline]
pub fn dot_i8(a: &[i8], b: &[i8]) -> i64 {
    // i32 lanes cannot overflow within a block of this many elements.
    const BLOCK: usize = 1 << 16;
    let n = a.len().min(b.len());
    let mut total = 0i64;
    let mut start = 0;
    while start < n {
        let end = (start + BLOCK).min(n);
        total += dot_i8_block(&a[start..end], &b[start..end]) as i64;
        start = end;
    }
    total
}

/// Whether [`dot_codes`] runs on AVX-512 VNNI (checked once by callers of hot loops).
#[inline]
pub fn has_vnni() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        x86::has_vnni512()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `sum(q[i] * row[i])` for int8 codes, where `qu[i] = q[i] + 128` and `row_sum = sum(row)`.
/// On CPUs with AVX-512 VNNI this is one `vpdpbusd` per 64 codes (unsigned x signed).
#[inline]
pub fn dot_codes(row: &[i8], q: &[i8], qu: &[u8], row_sum: i64) -> i64 {
    dot_codes_with(has_vnni(), row, q, qu, row_sum)
}

/// [`dot_codes`] with the CPU check done by the caller (`vnni` must come from [`has_vnni`]).
#[inline]
pub fn dot_codes_with(vnni: bool, row: &[i8], q: &[i8], qu: &[u8], row_sum: i64) -> i64 {
    #[cfg(target_arch = "x86_64")]
    if vnni {
        const BLOCK: usize = 1 << 16;
        let n = row.len().min(qu.len());
        let mut total = 0i64;
        let mut start = 0;
        while start < n {
            let end = (start + BLOCK).min(n);
            // SAFETY: the CPU supports the features the function is compiled for.
            total += unsafe { x86::dot_u8i8(&qu[start..end], &row[start..end]) } as i64;
            start = end;
        }
        return total - 128 * row_sum;
    }
    let _ = (vnni, qu, row_sum);
    dot_i8(row, q)
}

#[inline]
fn dot_i8_block(a: &[i8], b: &[i8]) -> i32 {
    #[cfg(target_arch = "x86_64")]
    if x86::has_avx2() {
        // SAFETY: as above.
        return unsafe { x86::dot_i8(a, b) };
    }
    portable::dot_i8(a, b)
}

/// Asks the CPU to start loading the cache line that holds `x` (a hint: no effect on the result,
/// none at all off x86-64), for a loop that knows which scattered entry it reads next.
#[inline(always)]
pub fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch reads nothing and never faults; SSE is part of x86-64.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(x as *const T as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// [`prefetch`] of every cache line of `s` (a scattered row about to be read).
#[inline]
pub fn prefetch_all<T>(s: &[T]) {
    let bytes = std::mem::size_of_val(s);
    let p = s.as_ptr() as *const u8;
    let mut o = 0;
    while o < bytes {
        // SAFETY: `o < bytes`, so the pointer stays inside `s`.
        prefetch(unsafe { &*p.add(o) });
        o += 64;
    }
}

/// Plain Rust versions: also the reference the SIMD versions are tested against.
pub mod portable {
    use super::{f16, LANES};

    pub fn dot(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let (a, b) = (&a[..n], &b[..n]);
        let mut acc = [0f32; LANES];
        let mut ca = a.chunks_exact(LANES);
        let mut cb = b.chunks_exact(LANES);
        for (x, y) in (&mut ca).zip(&mut cb) {
            for j in 0..LANES {
                acc[j] += x[j] * y[j];
            }
        }
        let tail: f32 = ca
            .remainder()
            .iter()
            .zip(cb.remainder())
            .map(|(x, y)| x * y)
            .sum();
        acc.iter().sum::<f32>() + tail
    }

    pub fn dot_and_sqnorm(a: &[f32], q: &[f32]) -> (f32, f32) {
        let n = a.len().min(q.len());
        let (a, q) = (&a[..n], &q[..n]);
        let mut d = [0f32; LANES];
        let mut s = [0f32; LANES];
        let mut ca = a.chunks_exact(LANES);
        let mut cq = q.chunks_exact(LANES);
        for (x, y) in (&mut ca).zip(&mut cq) {
            for j in 0..LANES {
                d[j] += x[j] * y[j];
                s[j] += x[j] * x[j];
            }
        }
        let (mut dt, mut st) = (0f32, 0f32);
        for (x, y) in ca.remainder().iter().zip(cq.remainder()) {
            dt += x * y;
            st += x * x;
        }
        (d.iter().sum::<f32>() + dt, s.iter().sum::<f32>() + st)
    }

    pub fn dot_f16(a: &[f16], b: &[f32]) -> f32 {
        let mut buf = [0f32; 64];
        let mut total = 0f32;
        for (ca, cb) in a.chunks(64).zip(b.chunks(64)) {
            let n = ca.len().min(cb.len());
            for (o, x) in buf[..n].iter_mut().zip(ca) {
                *o = x.to_f32();
            }
            total += dot(&buf[..n], &cb[..n]);
        }
        total
    }

    pub fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        a.iter().zip(b).map(|(&x, &y)| x as i32 * y as i32).sum()
    }
}

#[cfg(target_arch = "x86_64")]
#[allow(unsafe_op_in_unsafe_fn)]
mod x86 {
    use super::f16;
    use std::arch::x86_64::*;

    /// Bytes ahead of the current position that the streaming kernels prefetch: rows are read
    /// one after another, and the hardware prefetcher alone leaves ~25% of the bandwidth unused
    /// on the machines we measured (benches/README.md).
    const AHEAD: usize = 4096;

    #[inline(always)]
    unsafe fn prefetch<T>(p: *const T, i: usize) {
        // `wrapping_add`: the address may lie past the slice; a prefetch never faults.
        let b = (p as *const i8).wrapping_add(i * std::mem::size_of::<T>() + AHEAD);
        _mm_prefetch::<_MM_HINT_T0>(b);
    }

    #[inline]
    pub fn has_avx2_fma() -> bool {
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
    }

    #[inline]
    pub fn has_f16c() -> bool {
        has_avx2_fma() && is_x86_feature_detected!("f16c")
    }

    #[inline]
    pub fn has_avx2() -> bool {
        is_x86_feature_detected!("avx2")
    }

    #[inline]
    pub fn has_avx512() -> bool {
        is_x86_feature_detected!("avx512f")
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn dot512(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let mut s0 = _mm512_setzero_ps();
        let mut s1 = _mm512_setzero_ps();
        let mut i = 0;
        while i + 32 <= n {
            prefetch(pa, i);
            prefetch(pa, i + 16);
            s0 = _mm512_fmadd_ps(_mm512_loadu_ps(pa.add(i)), _mm512_loadu_ps(pb.add(i)), s0);
            s1 = _mm512_fmadd_ps(
                _mm512_loadu_ps(pa.add(i + 16)),
                _mm512_loadu_ps(pb.add(i + 16)),
                s1,
            );
            i += 32;
        }
        if i + 16 <= n {
            s0 = _mm512_fmadd_ps(_mm512_loadu_ps(pa.add(i)), _mm512_loadu_ps(pb.add(i)), s0);
            i += 16;
        }
        let mut total = _mm512_reduce_add_ps(_mm512_add_ps(s0, s1));
        while i < n {
            total += *pa.add(i) * *pb.add(i);
            i += 1;
        }
        total
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn dot2_512(a: &[f32], x: &[f32], y: &[f32]) -> (f32, f32) {
        let n = a.len().min(x.len()).min(y.len());
        let (pa, px, py) = (a.as_ptr(), x.as_ptr(), y.as_ptr());
        let mut sx0 = _mm512_setzero_ps();
        let mut sx1 = _mm512_setzero_ps();
        let mut sy0 = _mm512_setzero_ps();
        let mut sy1 = _mm512_setzero_ps();
        let mut i = 0;
        while i + 32 <= n {
            prefetch(pa, i);
            prefetch(pa, i + 16);
            let a0 = _mm512_loadu_ps(pa.add(i));
            let a1 = _mm512_loadu_ps(pa.add(i + 16));
            sx0 = _mm512_fmadd_ps(a0, _mm512_loadu_ps(px.add(i)), sx0);
            sx1 = _mm512_fmadd_ps(a1, _mm512_loadu_ps(px.add(i + 16)), sx1);
            sy0 = _mm512_fmadd_ps(a0, _mm512_loadu_ps(py.add(i)), sy0);
            sy1 = _mm512_fmadd_ps(a1, _mm512_loadu_ps(py.add(i + 16)), sy1);
            i += 32;
        }
        if i + 16 <= n {
            let a0 = _mm512_loadu_ps(pa.add(i));
            sx0 = _mm512_fmadd_ps(a0, _mm512_loadu_ps(px.add(i)), sx0);
            sy0 = _mm512_fmadd_ps(a0, _mm512_loadu_ps(py.add(i)), sy0);
            i += 16;
        }
        let mut tx = _mm512_reduce_add_ps(_mm512_add_ps(sx0, sx1));
        let mut ty = _mm512_reduce_add_ps(_mm512_add_ps(sy0, sy1));
        while i < n {
            tx += *pa.add(i) * *px.add(i);
            ty += *pa.add(i) * *py.add(i);
            i += 1;
        }
        (tx, ty)
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn dot_f16_512(a: &[f16], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let pa = a.as_ptr() as *const u16;
        let pb = b.as_ptr();
        let mut s0 = _mm512_setzero_ps();
        let mut s1 = _mm512_setzero_ps();
        let mut i = 0;
        while i + 32 <= n {
            prefetch(pa, i);
            let x0 = _mm512_cvtph_ps(_mm256_loadu_si256(pa.add(i) as *const __m256i));
            let x1 = _mm512_cvtph_ps(_mm256_loadu_si256(pa.add(i + 16) as *const __m256i));
            s0 = _mm512_fmadd_ps(x0, _mm512_loadu_ps(pb.add(i)), s0);
            s1 = _mm512_fmadd_ps(x1, _mm512_loadu_ps(pb.add(i + 16)), s1);
            i += 32;
        }
        let mut total = _mm512_reduce_add_ps(_mm512_add_ps(s0, s1));
        while i < n {
            total += a[i].to_f32() * *pb.add(i);
            i += 1;
        }
        total
    }

    #[target_feature(enable = "avx512f")]
    pub unsafe fn dot2_f16_512(a: &[f16], x: &[f32], y: &[f32]) -> (f32, f32) {
        let n = a.len().min(x.len()).min(y.len());
        let pa = a.as_ptr() as *const u16;
        let (px, py) = (x.as_ptr(), y.as_ptr());
        let mut sx = _mm512_setzero_ps();
        let mut sy = _mm512_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            prefetch(pa, i);
            let a0 = _mm512_cvtph_ps(_mm256_loadu_si256(pa.add(i) as *const __m256i));
            sx = _mm512_fmadd_ps(a0, _mm512_loadu_ps(px.add(i)), sx);
            sy = _mm512_fmadd_ps(a0, _mm512_loadu_ps(py.add(i)), sy);
            i += 16;
        }
        let mut tx = _mm512_reduce_add_ps(sx);
        let mut ty = _mm512_reduce_add_ps(sy);
        while i < n {
            let v = a[i].to_f32();
            tx += v * *px.add(i);
            ty += v * *py.add(i);
            i += 1;
        }
        (tx, ty)
    }

    #[inline]
    pub fn has_vnni512() -> bool {
        is_x86_feature_detected!("avx512f")
            && is_x86_feature_detected!("avx512bw")
            && is_x86_feature_detected!("avx512vnni")
    }

    #[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
    pub unsafe fn dot_u8i8(u: &[u8], s: &[i8]) -> i32 {
        let n = u.len().min(s.len());
        let (pu, ps) = (u.as_ptr(), s.as_ptr());
        let mut a0 = _mm512_setzero_si512();
        let mut a1 = _mm512_setzero_si512();
        let mut i = 0;
        while i + 128 <= n {
            prefetch(ps, i);
            prefetch(ps, i + 64);
            let u0 = _mm512_loadu_epi8(pu.add(i) as *const i8);
            let s0 = _mm512_loadu_epi8(ps.add(i));
            let u1 = _mm512_loadu_epi8(pu.add(i + 64) as *const i8);
            let s1 = _mm512_loadu_epi8(ps.add(i + 64));
            a0 = _mm512_dpbusd_epi32(a0, u0, s0);
            a1 = _mm512_dpbusd_epi32(a1, u1, s1);
            i += 128;
        }
        while i + 64 <= n {
            let u0 = _mm512_loadu_epi8(pu.add(i) as *const i8);
            let s0 = _mm512_loadu_epi8(ps.add(i));
            a0 = _mm512_dpbusd_epi32(a0, u0, s0);
            i += 64;
        }
        let mut total = _mm512_reduce_add_epi32(_mm512_add_epi32(a0, a1));
        while i < n {
            total += *pu.add(i) as i32 * *ps.add(i) as i32;
            i += 1;
        }
        total
    }

    #[inline]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn hsum(v: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
        let sh = _mm_movehdup_ps(s);
        let s2 = _mm_add_ps(s, sh);
        let hi = _mm_movehl_ps(sh, s2);
        _mm_cvtss_f32(_mm_add_ss(s2, hi))
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot(a: &[f32], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let mut s0 = _mm256_setzero_ps();
        let mut s1 = _mm256_setzero_ps();
        let mut s2 = _mm256_setzero_ps();
        let mut s3 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 32 <= n {
            prefetch(pa, i);
            prefetch(pa, i + 16);
            s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
            s1 = _mm256_fmadd_ps(
                _mm256_loadu_ps(pa.add(i + 8)),
                _mm256_loadu_ps(pb.add(i + 8)),
                s1,
            );
            s2 = _mm256_fmadd_ps(
                _mm256_loadu_ps(pa.add(i + 16)),
                _mm256_loadu_ps(pb.add(i + 16)),
                s2,
            );
            s3 = _mm256_fmadd_ps(
                _mm256_loadu_ps(pa.add(i + 24)),
                _mm256_loadu_ps(pb.add(i + 24)),
                s3,
            );
            i += 32;
        }
        while i + 8 <= n {
            s0 = _mm256_fmadd_ps(_mm256_loadu_ps(pa.add(i)), _mm256_loadu_ps(pb.add(i)), s0);
            i += 8;
        }
        let mut total = hsum(_mm256_add_ps(_mm256_add_ps(s0, s1), _mm256_add_ps(s2, s3)));
        while i < n {
            total += *pa.add(i) * *pb.add(i);
            i += 1;
        }
        total
    }

    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn dot_and_sqnorm(a: &[f32], q: &[f32]) -> (f32, f32) {
        let n = a.len().min(q.len());
        let (pa, pq) = (a.as_ptr(), q.as_ptr());
        let mut d0 = _mm256_setzero_ps();
        let mut d1 = _mm256_setzero_ps();
        let mut n0 = _mm256_setzero_ps();
        let mut n1 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            prefetch(pa, i);
            let x0 = _mm256_loadu_ps(pa.add(i));
            let x1 = _mm256_loadu_ps(pa.add(i + 8));
            d0 = _mm256_fmadd_ps(x0, _mm256_loadu_ps(pq.add(i)), d0);
            d1 = _mm256_fmadd_ps(x1, _mm256_loadu_ps(pq.add(i + 8)), d1);
            n0 = _mm256_fmadd_ps(x0, x0, n0);
            n1 = _mm256_fmadd_ps(x1, x1, n1);
            i += 16;
        }
        let mut dt = hsum(_mm256_add_ps(d0, d1));
        let mut nt = hsum(_mm256_add_ps(n0, n1));
        while i < n {
            let x = *pa.add(i);
            dt += x * *pq.add(i);
            nt += x * x;
            i += 1;
        }
        (dt, nt)
    }

    #[target_feature(enable = "avx2,fma,f16c")]
    pub unsafe fn dot_f16(a: &[f16], b: &[f32]) -> f32 {
        let n = a.len().min(b.len());
        let pa = a.as_ptr() as *const u16;
        let pb = b.as_ptr();
        let mut s0 = _mm256_setzero_ps();
        let mut s1 = _mm256_setzero_ps();
        let mut i = 0;
        while i + 16 <= n {
            prefetch(pa, i);
            let x0 = _mm256_cvtph_ps(_mm_loadu_si128(pa.add(i) as *const __m128i));
            let x1 = _mm256_cvtph_ps(_mm_loadu_si128(pa.add(i + 8) as *const __m128i));
            s0 = _mm256_fmadd_ps(x0, _mm256_loadu_ps(pb.add(i)), s0);
            s1 = _mm256_fmadd_ps(x1, _mm256_loadu_ps(pb.add(i + 8)), s1);
            i += 16;
        }
        let mut total = hsum(_mm256_add_ps(s0, s1));
        while i < n {
            total += a[i].to_f32() * *pb.add(i);
            i += 1;
        }
        total
    }

    #[target_feature(enable = "avx2")]
    pub unsafe fn dot_i8(a: &[i8], b: &[i8]) -> i32 {
        let n = a.len().min(b.len());
        let (pa, pb) = (a.as_ptr(), b.as_ptr());
        let ones = _mm256_set1_epi16(1);
        let mut acc = _mm256_setzero_si256();
        let mut i = 0;
        while i + 32 <= n {
            prefetch(pa, i);
            let va = _mm256_loadu_si256(pa.add(i) as *const __m256i);
            let vb = _mm256_loadu_si256(pb.add(i) as *const __m256i);
            // |a| * (b with a's sign): unsigned x signed pairs, no saturation for codes in [-127, 127].
            let pairs = _mm256_maddubs_epi16(_mm256_abs_epi8(va), _mm256_sign_epi8(vb, va));
            acc = _mm256_add_epi32(acc, _mm256_madd_epi16(pairs, ones));
            i += 32;
        }
        let lo = _mm256_castsi256_si128(acc);
        let hi = _mm256_extracti128_si256(acc, 1);
        let s = _mm_add_epi32(lo, hi);
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b01_00_11_10));
        let s = _mm_add_epi32(s, _mm_shuffle_epi32(s, 0b10_11_00_01));
        let mut total = _mm_cvtsi128_si32(s);
        while i < n {
            total += *pa.add(i) as i32 * *pb.add(i) as i32;
            i += 1;
        }
        total
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: u32) -> Vec<f32> {
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 17;
                s ^= s << 5;
                (s as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn dot2_rounds_each_dot_as_dot_does() {
        // The lazy MMR refresh computes two dots per read with `dot2`; its answers (and
        // scores) stay bit-identical only if each of them equals `dot`'s, bit for bit.
        for n in (0..200).chain([767, 768, 769, 1024, 1536]) {
            let a = data(n, 7 + n as u32);
            let (x, y) = (data(n, 3000 + n as u32), data(n, 5000 + n as u32));
            let (dx, dy) = dot2(&a, &x, &y);
            assert_eq!(dx.to_bits(), dot(&a, &x).to_bits(), "n={n}");
            assert_eq!(dy.to_bits(), dot(&a, &y).to_bits(), "n={n}");
        }
    }

    #[test]
    fn simd_matches_portable_for_all_lengths() {
        for n in 0..200 {
            let a = data(n, 1 + n as u32);
            let b = data(n, 1000 + n as u32);
            let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            assert!((dot(&a, &b) as f64 - exact).abs() < 1e-4, "dot n={n}");
            assert!((portable::dot(&a, &b) as f64 - exact).abs() < 1e-4);
            let (d, s) = dot_and_sqnorm(&a, &b);
            let sq: f64 = a.iter().map(|x| *x as f64 * *x as f64).sum();
            assert!((d as f64 - exact).abs() < 1e-4 && (s as f64 - sq).abs() < 1e-4);
            let h: Vec<f16> = a.iter().map(|&x| f16::from_f32(x)).collect();
            let hexact: f64 = h.iter().zip(&b).map(|(x, y)| x.to_f64() * *y as f64).sum();
            assert!((dot_f16(&h, &b) as f64 - hexact).abs() < 1e-4, "f16 n={n}");
            let (x, y) = dot2(&a, &b, &a);
            assert!(
                (x as f64 - exact).abs() < 1e-4 && (y as f64 - sq).abs() < 1e-4,
                "dot2 n={n}"
            );
            let (x, y) = dot2_f16(&h, &b, &b);
            assert!((x as f64 - hexact).abs() < 1e-4 && (y as f64 - hexact).abs() < 1e-4);
            let ia: Vec<i8> = a.iter().map(|x| (x * 127.0).round() as i8).collect();
            let ib: Vec<i8> = b.iter().map(|x| (x * 127.0).round() as i8).collect();
            let iexact: i64 = ia.iter().zip(&ib).map(|(x, y)| *x as i64 * *y as i64).sum();
            assert_eq!(dot_i8(&ia, &ib), iexact, "i8 n={n}");
            let ub: Vec<u8> = ib.iter().map(|&x| (x as i16 + 128) as u8).collect();
            let sum_a: i64 = ia.iter().map(|&x| x as i64).sum();
            assert_eq!(dot_codes(&ia, &ib, &ub, sum_a), iexact, "codes n={n}");
        }
    }

    /// Every compiled code path, not only the one this CPU dispatches to.
    #[test]
    fn every_kernel_variant_agrees() {
        for n in [0usize, 1, 7, 15, 16, 31, 32, 33, 100, 768, 1000] {
            let a = data(n, 3 + n as u32);
            let b = data(n, 77 + n as u32);
            let exact: f64 = a.iter().zip(&b).map(|(x, y)| *x as f64 * *y as f64).sum();
            let sq: f64 = a.iter().map(|x| *x as f64 * *x as f64).sum();
            let h: Vec<f16> = a.iter().map(|&x| f16::from_f32(x)).collect();
            let hexact: f64 = h.iter().zip(&b).map(|(x, y)| x.to_f64() * *y as f64).sum();
            let ia: Vec<i8> = a.iter().map(|x| (x * 127.0).round() as i8).collect();
            let ib: Vec<i8> = b.iter().map(|x| (x * 127.0).round() as i8).collect();
            let iexact: i64 = ia.iter().zip(&ib).map(|(x, y)| *x as i64 * *y as i64).sum();
            let close = |x: f32, want: f64| (x as f64 - want).abs() < 1e-4;
            let (d, s) = portable::dot_and_sqnorm(&a, &b);
            assert!(close(portable::dot(&a, &b), exact) && close(d, exact) && close(s, sq));
            assert!(close(portable::dot_f16(&h, &b), hexact));
            assert_eq!(portable::dot_i8(&ia, &ib) as i64, iexact);
            #[cfg(target_arch = "x86_64")]
            unsafe {
                if x86::has_avx2_fma() {
                    let (d, s) = x86::dot_and_sqnorm(&a, &b);
                    assert!(close(x86::dot(&a, &b), exact) && close(d, exact) && close(s, sq));
                    assert_eq!(x86::dot_i8(&ia, &ib) as i64, iexact);
                }
                if x86::has_f16c() {
                    assert!(close(x86::dot_f16(&h, &b), hexact));
                }
                if x86::has_avx512() {
                    let (x, y) = x86::dot2_512(&a, &b, &a);
                    assert!(close(x86::dot512(&a, &b), exact) && close(x, exact) && close(y, sq));
                    assert!(close(x86::dot_f16_512(&h, &b), hexact));
                    let (x, y) = x86::dot2_f16_512(&h, &b, &b);
                    assert!(close(x, hexact) && close(y, hexact));
                }
                if x86::has_vnni512() {
                    let ub: Vec<u8> = ib.iter().map(|&x| (x as i16 + 128) as u8).collect();
                    let sum_a: i64 = ia.iter().map(|&x| x as i64).sum();
                    assert_eq!(x86::dot_u8i8(&ub, &ia) as i64 - 128 * sum_a, iexact);
                }
            }
        }
    }

    #[test]
    fn i8_extremes_do_not_saturate() {
        let a = vec![-127i8; 4096];
        let b = vec![-127i8; 4096];
        assert_eq!(dot_i8(&a, &b), 4096 * 127 * 127);
        let c = vec![127i8; 4096];
        assert_eq!(dot_i8(&a, &c), -(4096 * 127 * 127));
    }
}
