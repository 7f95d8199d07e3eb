//! AVX2 + FMA intrinsics for the fused kernels of the `fma` level (`f32` only; see
//! `fused_rows` and `fused_backward_heads` in `fused_heads.rs`, whose generic code they replace for
//! `f32` and whose order of operations they keep, term for term: the same bits).
//!
//! # Why intrinsics
//!
//! The generic kernels are written on `[T; B]` blocks and left to LLVM's vectorisers. For the
//! fused kernels that did not work: the activation's select and the ReLU6 mask stayed scalar
//! (callgrind: the acting pass took 2300 instructions instead of 1300, the backward pass 3×).
//! Here every vector operation is spelled out, so what runs is what is written.
//!
//! # Safety
//!
//! Every function needs AVX2 and FMA (`#[target_feature]`); the callers run only at the `fma`
//! level, which `Kernels::available` allows only on such a CPU. Slices are checked up front
//! (`assert!`), after which the loops read and write through raw pointers within those bounds.

#![cfg(target_arch = "x86_64")]

use std::arch::x86_64::*;

/// The activation of the fused kernels: the two the intrinsics cover (tanh stays generic).
#[derive(Clone, Copy, PartialEq, Eq)]
pub(super) enum Relu {
    /// min(max(z, 0), 6).
    Six,
    /// max(z, 0).
    Plain,
}

/// `relu6` / `relu` of `activation.rs` on 8 lanes. `max_ps(z, 0)` is `z > 0 ? z : 0` and
/// `min_ps(z, 6)` is `z < 6 ? z : 6`, lane for lane (NaN and −0 included): the scalar selects.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn activate(z: __m256, act: Relu) -> __m256 {
    let z = _mm256_max_ps(z, _mm256_setzero_ps());
    match act {
        Relu::Six => _mm256_min_ps(z, _mm256_set1_ps(6.0)),
        Relu::Plain => z,
    }
}

/// d·1 where f'(z) = 1, d·0 elsewhere (`Scalar::keep_or_zero`: a product, not a select).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn mask(d: __m256, z: __m256, act: Relu) -> __m256 {
    let keep = _mm256_cmp_ps::<_CMP_GT_OQ>(z, _mm256_setzero_ps());
    let keep = match act {
        Relu::Six => _mm256_and_ps(keep, _mm256_cmp_ps::<_CMP_LT_OQ>(z, _mm256_set1_ps(6.0))),
        Relu::Plain => keep,
    };
    _mm256_mul_ps(d, _mm256_and_ps(keep, _mm256_set1_ps(1.0)))
}

/// Lanes `0..r` set (r in 1..8): the mask of a block's last, partial vector.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn first_lanes(r: usize) -> __m256i {
    _mm256_cmpgt_epi32(
        _mm256_set1_epi32(r as i32),
        _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7),
    )
}

/// Stores lanes `0..r` of `v` at `p` (no masked store: `vmaskmovps` stores are slow).
///
/// # Safety
/// `p..p + r` must be writable.
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn store_first(p: *mut f32, v: __m256, r: usize) {
    let mut t = [0.0f32; 8];
    _mm256_storeu_ps(t.as_mut_ptr(), v);
    std::ptr::copy_nonoverlapping(t.as_ptr(), p, r);
}

/// ((s0 + s4) + (s1 + s5)) + ((s2 + s6) + (s3 + s7)): `dot`'s reduction of its 8 sums.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn reduce(v: __m256) -> f32 {
    let mut s = [0.0f32; 8];
    // SAFETY: `s` holds 8 floats.
    unsafe { _mm256_storeu_ps(s.as_mut_ptr(), v) };
    ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7]))
}

/// One row through the last hidden layer (W `[in][h]`, b) into z and a = f(z), returning the K
/// heads' dot products Σ_o a[o]·hw[k][o]. Hidden units by blocks of 32 (four registers), then 8,
/// then a partial vector; each head's 8 sums see the units in order, as `dot`'s do.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn forward_row<const K: usize, const NI: usize>(
    w: &[f32],
    b: &[f32],
    x: &[f32],
    z: &mut [f32],
    a: &mut [f32],
    hw: &[&[f32]; K],
    act: Relu,
) -> [f32; K] {
    let h = b.len();
    // NI > 0: the input size as a constant (the loops over the inputs unrolled, their
    // broadcasts hoisted out of the loop over the units); 0: `x.len()`.
    let n_in = if NI > 0 { NI } else { x.len() };
    assert_eq!(x.len(), n_in);
    let x = &x[..n_in];
    assert!(w.len() >= n_in * h && z.len() >= h && a.len() >= h);
    assert!(hw.iter().all(|v| v.len() >= h));
    let (wp, bp, zp, ap) = (w.as_ptr(), b.as_ptr(), z.as_mut_ptr(), a.as_mut_ptr());
    let hp: [*const f32; K] = std::array::from_fn(|k| hw[k].as_ptr());
    let mut acc = [_mm256_setzero_ps(); K];
    let mut o = 0;
    // SAFETY (all pointer accesses below): o + 32 ≤ h (then o + 8 ≤ h) and i < n_in, within the
    // lengths asserted above.
    unsafe {
        while o + 32 <= h {
            let mut v = [
                _mm256_loadu_ps(bp.add(o)),
                _mm256_loadu_ps(bp.add(o + 8)),
                _mm256_loadu_ps(bp.add(o + 16)),
                _mm256_loadu_ps(bp.add(o + 24)),
            ];
            for (i, &xi) in x.iter().enumerate() {
                let xi = _mm256_set1_ps(xi);
                let wr = wp.add(i * h + o);
                for (c, v) in v.iter_mut().enumerate() {
                    *v = _mm256_fmadd_ps(xi, _mm256_loadu_ps(wr.add(8 * c)), *v);
                }
            }
            for (c, &v) in v.iter().enumerate() {
                _mm256_storeu_ps(zp.add(o + 8 * c), v);
                let av = activate(v, act);
                _mm256_storeu_ps(ap.add(o + 8 * c), av);
                for k in 0..K {
                    acc[k] = _mm256_fmadd_ps(av, _mm256_loadu_ps(hp[k].add(o + 8 * c)), acc[k]);
                }
            }
            o += 32;
        }
        while o + 8 <= h {
            let mut v = _mm256_loadu_ps(bp.add(o));
            for (i, &xi) in x.iter().enumerate() {
                v = _mm256_fmadd_ps(_mm256_set1_ps(xi), _mm256_loadu_ps(wp.add(i * h + o)), v);
            }
            _mm256_storeu_ps(zp.add(o), v);
            let av = activate(v, act);
            _mm256_storeu_ps(ap.add(o), av);
            for k in 0..K {
                acc[k] = _mm256_fmadd_ps(av, _mm256_loadu_ps(hp[k].add(o)), acc[k]);
            }
            o += 8;
        }
    }
    // The last h mod 8 units as one partial vector (the same operations lane for lane as
    // the scalar loop they replace); their head terms summed one by one, as `dot`'s tail.
    let mut tail = [0.0f32; K];
    if o < h {
        let r = h - o;
        // SAFETY: lanes o..h only: masked loads, `store_first` of r lanes.
        unsafe {
            let m = first_lanes(r);
            let mut v = _mm256_maskload_ps(bp.add(o), m);
            for (i, &xi) in x.iter().enumerate() {
                let wv = _mm256_maskload_ps(wp.add(i * h + o), m);
                v = _mm256_fmadd_ps(_mm256_set1_ps(xi), wv, v);
            }
            store_first(zp.add(o), v, r);
            let av = activate(v, act);
            store_first(ap.add(o), av, r);
            let mut at = [0.0f32; 8];
            _mm256_storeu_ps(at.as_mut_ptr(), av);
            for k in 0..K {
                for (j, &av) in at[..r].iter().enumerate() {
                    tail[k] = av.mul_add(hw[k][o + j], tail[k]);
                }
            }
        }
    }
    std::array::from_fn(|k| reduce(acc[k]) + tail[k])
}

/// [`forward_row`] on `R` rows at once (x `[R][NI]`, z and a `[R][h]`), returning each row's K
/// heads' dot products: each block of 8 units' bias, weights and head weights are loaded once
/// for the R rows, and the R·K head sums are independent chains (one row's K sums are each one
/// chain of h/8 FMAs, the acting pass's latency bound). Row for row the same operations in the
/// same order as [`forward_row`], so the same bits. `NI` is the input size (1–4); `SIX` picks
/// relu6 (else relu).
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn forward_rows<const K: usize, const NI: usize, const R: usize, const SIX: bool>(
    w: &[f32],
    b: &[f32],
    x: &[f32],
    z: &mut [f32],
    a: &mut [f32],
    hw: &[&[f32]; K],
) -> [[f32; K]; R] {
    // The activation a constant (`SIX`: relu6, else relu): a run-time one is a branch in the
    // loop, which LLVM no longer moves out of it once the registers are all in use.
    let act = if SIX { Relu::Six } else { Relu::Plain };
    let h = b.len();
    assert!(NI > 0 && x.len() == R * NI);
    assert!(w.len() >= NI * h && z.len() >= R * h && a.len() >= R * h);
    assert!(hw.iter().all(|v| v.len() >= h));
    let (wp, bp, zp, ap) = (w.as_ptr(), b.as_ptr(), z.as_mut_ptr(), a.as_mut_ptr());
    let hp: [*const f32; K] = std::array::from_fn(|k| hw[k].as_ptr());
    let mut acc = [[_mm256_setzero_ps(); K]; R];
    let mut o = 0;
    // SAFETY (all pointer accesses below): o + 8 ≤ h, i < NI and r < R, within the lengths
    // asserted above.
    unsafe {
        while o + 8 <= h {
            let bv = _mm256_loadu_ps(bp.add(o));
            let wv: [__m256; NI] = std::array::from_fn(|i| _mm256_loadu_ps(wp.add(i * h + o)));
            let hv: [__m256; K] = std::array::from_fn(|k| _mm256_loadu_ps(hp[k].add(o)));
            for (r, acc) in acc.iter_mut().enumerate() {
                let mut v = bv;
                for (i, &wv) in wv.iter().enumerate() {
                    v = _mm256_fmadd_ps(_mm256_set1_ps(*x.get_unchecked(r * NI + i)), wv, v);
                }
                _mm256_storeu_ps(zp.add(r * h + o), v);
                let av = activate(v, act);
                _mm256_storeu_ps(ap.add(r * h + o), av);
                for k in 0..K {
                    acc[k] = _mm256_fmadd_ps(av, hv[k], acc[k]);
                }
            }
            o += 8;
        }
    }
    let mut tail = [[0.0f32; K]; R];
    if o < h {
        let rl = h - o;
        // SAFETY: lanes o..h only: masked loads, `store_first` of rl lanes.
        unsafe {
            let m = first_lanes(rl);
            let bv = _mm256_maskload_ps(bp.add(o), m);
            let wv: [__m256; NI] =
                std::array::from_fn(|i| _mm256_maskload_ps(wp.add(i * h + o), m));
            for (r, tail) in tail.iter_mut().enumerate() {
                let mut v = bv;
                for (i, &wv) in wv.iter().enumerate() {
                    v = _mm256_fmadd_ps(_mm256_set1_ps(*x.get_unchecked(r * NI + i)), wv, v);
                }
                store_first(zp.add(r * h + o), v, rl);
                let av = activate(v, act);
                store_first(ap.add(r * h + o), av, rl);
                let mut at = [0.0f32; 8];
                _mm256_storeu_ps(at.as_mut_ptr(), av);
                for k in 0..K {
                    for (j, &av) in at[..rl].iter().enumerate() {
                        tail[k] = av.mul_add(hw[k][o + j], tail[k]);
                    }
                }
            }
        }
    }
    std::array::from_fn(|r| std::array::from_fn(|k| reduce(acc[r][k]) + tail[r][k]))
}

/// Units `o..o + 8·C` of [`backward_one_layer`] (C vectors per block).
///
/// # Safety
/// `o + 8·C ≤ h`, and the pointers as [`backward_one_layer`] checked them.
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx2,fma")]
unsafe fn backward_block<const K: usize, const NI: usize, const SIX: bool, const C: usize>(
    o: usize,
    h: usize,
    n: usize,
    hw: &[&[f32]; K],
    ghp: &[*mut f32; K],
    dp: &[*const f32; K],
    app: *const f32,
    zp: *const f32,
    xp: *const f32,
    gwp: *mut f32,
    gbp: *mut f32,
) {
    let act = if SIX { Relu::Six } else { Relu::Plain };
    let ld =
        |p: *const f32| -> [__m256; C] { std::array::from_fn(|c| _mm256_loadu_ps(p.add(8 * c))) };
    let hv: [[__m256; C]; K] = std::array::from_fn(|k| ld(hw[k].as_ptr().add(o)));
    let mut gh: [[__m256; C]; K] = std::array::from_fn(|k| ld(ghp[k].add(o)));
    let mut bacc = ld(gbp.add(o));
    let mut wacc: [[__m256; C]; NI] = std::array::from_fn(|i| ld(gwp.add(i * h + o)));
    // One sample's terms, added to every accumulator (the samples in order).
    macro_rules! sample {
        ($s:expr) => {{
            let s = $s;
            let av = ld(app.add(s * h + o));
            let zv = ld(zp.add(s * h + o));
            let mut l = [_mm256_setzero_ps(); C];
            for k in 0..K {
                let dv = _mm256_set1_ps(*dp[k].add(s));
                for c in 0..C {
                    gh[k][c] = _mm256_fmadd_ps(dv, av[c], gh[k][c]);
                    l[c] = _mm256_fmadd_ps(dv, hv[k][c], l[c]);
                }
            }
            for c in 0..C {
                l[c] = mask(l[c], zv[c], act);
                bacc[c] = _mm256_add_ps(bacc[c], l[c]);
            }
            for (i, wa) in wacc.iter_mut().enumerate() {
                let xv = _mm256_set1_ps(*xp.add(s * NI + i));
                for c in 0..C {
                    wa[c] = _mm256_fmadd_ps(xv, l[c], wa[c]);
                }
            }
        }};
    }
    // Two samples per trip (the loop's own instructions were a fifth of the body).
    let mut s = 0;
    while s + 2 <= n {
        sample!(s);
        sample!(s + 1);
        s += 2;
    }
    if s < n {
        sample!(s);
    }
    let st = |p: *mut f32, v: [__m256; C]| {
        for (c, v) in v.into_iter().enumerate() {
            _mm256_storeu_ps(p.add(8 * c), v);
        }
    };
    for k in 0..K {
        st(ghp[k].add(o), gh[k]);
    }
    st(gbp.add(o), bacc);
    for (i, &wa) in wacc.iter().enumerate() {
        st(gwp.add(i * h + o), wa);
    }
}

/// The whole backward pass of a network with one hidden layer (x `[n][NI]` → h units → K
/// one-output heads), in one pass over the units by blocks of 8 or 16: the heads' weight gradients
/// gwh[k][o] += Σ_s d[k][s]·a[s][o], the hidden delta (Σ_k d[k][s]·hw[k][o])·f′(z[s][o]) kept
/// in registers (never stored), and from it the hidden layer's gradients gb[o] += Σ_s delta and
/// gw[i][o] += Σ_s x[s][i]·delta. Every sum in sample order from the old value, the delta's from
/// +0: term for term [`backward_heads`] then [`backward_params`], so the same bits, without the
/// `[n][h]` delta's stores and loads, and with K + 1 + NI independent chains per vector of
/// units instead of 2 or 4. `h` > 1 (a one-unit layer sums its bias gradient in another order).
#[allow(clippy::too_many_arguments)]
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn backward_one_layer<const K: usize, const NI: usize, const SIX: bool>(
    gwh: &mut [&mut [f32]; K],
    hw: &[&[f32]; K],
    d: &[&[f32]; K],
    x: &[f32],
    z: &[f32],
    a: &[f32],
    gw: &mut [f32],
    gb: &mut [f32],
) {
    // The activation a constant, as in `forward_rows`.
    let act = if SIX { Relu::Six } else { Relu::Plain };
    let h = hw[0].len();
    let n = d[0].len();
    assert!(NI > 0 && h > 1 && x.len() == n * NI);
    assert!(a.len() == n * h && z.len() == n * h && gw.len() == NI * h && gb.len() == h);
    assert!((0..K).all(|k| hw[k].len() == h && gwh[k].len() == h && d[k].len() == n));
    let (app, zp, xp) = (a.as_ptr(), z.as_ptr(), x.as_ptr());
    let (gwp, gbp) = (gw.as_mut_ptr(), gb.as_mut_ptr());
    let ghp: [*mut f32; K] = std::array::from_fn(|k| gwh[k].as_mut_ptr());
    let dp: [*const f32; K] = std::array::from_fn(|k| d[k].as_ptr());
    let zero = _mm256_setzero_ps();
    let mut o = 0;
    // SAFETY (all pointer accesses below): o + 8 ≤ h, s < n, i < NI and k < K, within the
    // lengths asserted above.
    unsafe {
        // One head (the critic): blocks of 16 units (two vectors: each broadcast of d and x
        // serves both), then 8. Two heads: 8 (at 16 the 2·(2 + 1 + 3) accumulators and the
        // heads' weights do not fit in the 16 registers; callgrind: 55 instructions per 16
        // units and sample, with spills, against 2 × 25).
        while K == 1 && o + 16 <= h {
            backward_block::<K, NI, SIX, 2>(o, h, n, hw, &ghp, &dp, app, zp, xp, gwp, gbp);
            o += 16;
        }
        while o + 8 <= h {
            backward_block::<K, NI, SIX, 1>(o, h, n, hw, &ghp, &dp, app, zp, xp, gwp, gbp);
            o += 8;
        }
        if o < h {
            // The last h mod 8 units as one partial vector, lane for lane the same operations:
            // masked loads, `store_first` of r lanes.
            let r = h - o;
            let m = first_lanes(r);
            let hv: [__m256; K] =
                std::array::from_fn(|k| _mm256_maskload_ps(hw[k].as_ptr().add(o), m));
            let mut gh: [__m256; K] = std::array::from_fn(|k| _mm256_maskload_ps(ghp[k].add(o), m));
            let mut bacc = _mm256_maskload_ps(gbp.add(o), m);
            let mut wacc: [__m256; NI] =
                std::array::from_fn(|i| _mm256_maskload_ps(gwp.add(i * h + o), m));
            for s in 0..n {
                let av = _mm256_maskload_ps(app.add(s * h + o), m);
                let mut l = zero;
                for k in 0..K {
                    let dv = _mm256_set1_ps(*dp[k].add(s));
                    gh[k] = _mm256_fmadd_ps(dv, av, gh[k]);
                    l = _mm256_fmadd_ps(dv, hv[k], l);
                }
                let l = mask(l, _mm256_maskload_ps(zp.add(s * h + o), m), act);
                bacc = _mm256_add_ps(bacc, l);
                for (i, wa) in wacc.iter_mut().enumerate() {
                    *wa = _mm256_fmadd_ps(_mm256_set1_ps(*xp.add(s * NI + i)), l, *wa);
                }
            }
            for k in 0..K {
                store_first(ghp[k].add(o), gh[k], r);
            }
            store_first(gbp.add(o), bacc, r);
            for (i, &wa) in wacc.iter().enumerate() {
                store_first(gwp.add(i * h + o), wa, r);
            }
        }
    }
}

/// The backward pass of K one-output heads on the last hidden layer (a, z `[n][h]`):
/// gw[k][o] += Σ_s d[k][s]·a[s][o] (sample order), and delta[s][o] =
/// (Σ_k d[k][s]·hw[k][o])·f'(z[s][o]), assigned, the sum starting from +0 as the unfused
/// kernel's zero-filled delta did. Units by blocks of 16 (two registers), then 8, then one.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn backward_heads<const K: usize>(
    gw: &mut [&mut [f32]; K],
    hw: &[&[f32]; K],
    d: &[&[f32]; K],
    a: &[f32],
    z: &[f32],
    delta: &mut [f32],
    act: Relu,
) {
    let h = hw[0].len();
    let n = d[0].len();
    assert!(a.len() == n * h && z.len() == n * h && delta.len() == n * h);
    assert!((0..K).all(|k| hw[k].len() == h && gw[k].len() == h && d[k].len() == n));
    let (app, zp, dp) = (a.as_ptr(), z.as_ptr(), delta.as_mut_ptr());
    let zero = _mm256_setzero_ps();
    let mut o = 0;
    // SAFETY (all pointer accesses below): o + 16 ≤ h (then o + 8 ≤ h) and s < n, within the
    // lengths asserted above.
    unsafe {
        while o + 16 <= h {
            for k in 0..K {
                let g = gw[k].as_mut_ptr().add(o);
                let (mut g0, mut g1) = (_mm256_loadu_ps(g), _mm256_loadu_ps(g.add(8)));
                for (s, &dv) in d[k].iter().enumerate() {
                    let dv = _mm256_set1_ps(dv);
                    let ar = app.add(s * h + o);
                    g0 = _mm256_fmadd_ps(dv, _mm256_loadu_ps(ar), g0);
                    g1 = _mm256_fmadd_ps(dv, _mm256_loadu_ps(ar.add(8)), g1);
                }
                _mm256_storeu_ps(g, g0);
                _mm256_storeu_ps(g.add(8), g1);
            }
            let wk: [[__m256; 2]; K] = std::array::from_fn(|k| {
                let p = hw[k].as_ptr().add(o);
                [_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8))]
            });
            for s in 0..n {
                let (mut l0, mut l1) = (zero, zero);
                for k in 0..K {
                    let dv = _mm256_set1_ps(*d[k].get_unchecked(s));
                    l0 = _mm256_fmadd_ps(dv, wk[k][0], l0);
                    l1 = _mm256_fmadd_ps(dv, wk[k][1], l1);
                }
                let r = s * h + o;
                let l0 = mask(l0, _mm256_loadu_ps(zp.add(r)), act);
                let l1 = mask(l1, _mm256_loadu_ps(zp.add(r + 8)), act);
                _mm256_storeu_ps(dp.add(r), l0);
                _mm256_storeu_ps(dp.add(r + 8), l1);
            }
            o += 16;
        }
        while o + 8 <= h {
            for k in 0..K {
                let g = gw[k].as_mut_ptr().add(o);
                let mut g0 = _mm256_loadu_ps(g);
                for (s, &dv) in d[k].iter().enumerate() {
                    g0 = _mm256_fmadd_ps(
                        _mm256_set1_ps(dv),
                        _mm256_loadu_ps(app.add(s * h + o)),
                        g0,
                    );
                }
                _mm256_storeu_ps(g, g0);
            }
            let wk: [__m256; K] = std::array::from_fn(|k| _mm256_loadu_ps(hw[k].as_ptr().add(o)));
            for s in 0..n {
                let mut l0 = zero;
                for k in 0..K {
                    l0 = _mm256_fmadd_ps(_mm256_set1_ps(*d[k].get_unchecked(s)), wk[k], l0);
                }
                let r = s * h + o;
                _mm256_storeu_ps(dp.add(r), mask(l0, _mm256_loadu_ps(zp.add(r)), act));
            }
            o += 8;
        }
    }
    if o < h {
        // The last h mod 8 units as one partial vector, lane for lane the scalar loop's
        // operations. SAFETY: lanes o..h only: masked loads, `store_first` of r lanes.
        let r = h - o;
        unsafe {
            let m = first_lanes(r);
            for k in 0..K {
                let g = gw[k].as_mut_ptr().add(o);
                let mut g0 = _mm256_maskload_ps(g, m);
                for (s, &dv) in d[k].iter().enumerate() {
                    let av = _mm256_maskload_ps(app.add(s * h + o), m);
                    g0 = _mm256_fmadd_ps(_mm256_set1_ps(dv), av, g0);
                }
                store_first(g, g0, r);
            }
            let wk: [__m256; K] =
                std::array::from_fn(|k| _mm256_maskload_ps(hw[k].as_ptr().add(o), m));
            for s in 0..n {
                let mut l0 = zero;
                for k in 0..K {
                    l0 = _mm256_fmadd_ps(_mm256_set1_ps(*d[k].get_unchecked(s)), wk[k], l0);
                }
                let r0 = s * h + o;
                let zv = _mm256_maskload_ps(zp.add(r0), m);
                store_first(dp.add(r0), mask(l0, zv, act), r);
            }
        }
    }
}

/// gW[i][o] += Σ_s x[s][i]·d[s][o] and gb[o] += Σ_s d[s][o], sums in sample order from the
/// old values (`linear_backward_params` of `kernels.rs` for `out_dim` > 1, term for term). Outputs
/// by blocks of 32 (four registers), then 8, then one; the block's bias gradient, then each
/// input's weight gradients, each summed over the samples in registers and stored once.
#[inline]
#[target_feature(enable = "avx2,fma")]
pub(super) fn backward_params(
    gw: &mut [f32],
    gb: &mut [f32],
    x: &[f32],
    d: &[f32],
    in_dim: usize,
    out_dim: usize,
) {
    let n = d.len() / out_dim;
    assert!(gw.len() == in_dim * out_dim && gb.len() == out_dim);
    assert!(x.len() == n * in_dim && d.len() == n * out_dim);
    let (gwp, gbp, xp, dp) = (gw.as_mut_ptr(), gb.as_mut_ptr(), x.as_ptr(), d.as_ptr());
    let mut o = 0;
    // SAFETY (all pointer accesses below): o + 32 ≤ out_dim (then o + 8 ≤ out_dim), i < in_dim
    // and s < n, within the lengths asserted above.
    unsafe {
        while o + 32 <= out_dim {
            let load4 = |p: *const f32| {
                [
                    _mm256_loadu_ps(p),
                    _mm256_loadu_ps(p.add(8)),
                    _mm256_loadu_ps(p.add(16)),
                    _mm256_loadu_ps(p.add(24)),
                ]
            };
            let store4 = |p: *mut f32, v: [__m256; 4]| {
                for (c, v) in v.into_iter().enumerate() {
                    _mm256_storeu_ps(p.add(8 * c), v);
                }
            };
            let mut acc = load4(gbp.add(o));
            for s in 0..n {
                let dr = load4(dp.add(s * out_dim + o));
                for c in 0..4 {
                    acc[c] = _mm256_add_ps(acc[c], dr[c]);
                }
            }
            store4(gbp.add(o), acc);
            for i in 0..in_dim {
                let g = gwp.add(i * out_dim + o);
                let mut acc = load4(g);
                for s in 0..n {
                    let xi = _mm256_set1_ps(*xp.add(s * in_dim + i));
                    let dr = dp.add(s * out_dim + o);
                    for (c, a) in acc.iter_mut().enumerate() {
                        *a = _mm256_fmadd_ps(xi, _mm256_loadu_ps(dr.add(8 * c)), *a);
                    }
                }
                store4(g, acc);
            }
            o += 32;
        }
        while o + 8 <= out_dim {
            let mut acc = _mm256_loadu_ps(gbp.add(o));
            for s in 0..n {
                acc = _mm256_add_ps(acc, _mm256_loadu_ps(dp.add(s * out_dim + o)));
            }
            _mm256_storeu_ps(gbp.add(o), acc);
            for i in 0..in_dim {
                let g = gwp.add(i * out_dim + o);
                let mut acc = _mm256_loadu_ps(g);
                for s in 0..n {
                    let xi = _mm256_set1_ps(*xp.add(s * in_dim + i));
                    acc = _mm256_fmadd_ps(xi, _mm256_loadu_ps(dp.add(s * out_dim + o)), acc);
                }
                _mm256_storeu_ps(g, acc);
            }
            o += 8;
        }
    }
    if o < out_dim {
        // The last out_dim mod 8 outputs as one partial vector, lane for lane the scalar
        // loop's operations. SAFETY: lanes o..out_dim only: masked loads, `store_first`.
        let r = out_dim - o;
        unsafe {
            let m = first_lanes(r);
            let mut acc = _mm256_maskload_ps(gbp.add(o), m);
            for s in 0..n {
                acc = _mm256_add_ps(acc, _mm256_maskload_ps(dp.add(s * out_dim + o), m));
            }
            store_first(gbp.add(o), acc, r);
            for i in 0..in_dim {
                let g = gwp.add(i * out_dim + o);
                let mut acc = _mm256_maskload_ps(g, m);
                for s in 0..n {
                    let xi = _mm256_set1_ps(*xp.add(s * in_dim + i));
                    let dv = _mm256_maskload_ps(dp.add(s * out_dim + o), m);
                    acc = _mm256_fmadd_ps(xi, dv, acc);
                }
                store_first(g, acc, r);
            }
        }
    }
}

#[cfg(test)]
mod tests;
