//! The `fma` level's fused kernels of the last hidden layer with one or two one-output heads:
//! their generic code and the dispatch to the intrinsics of `fused.rs`.
//!
//! Fused kernels of the `fma` level, for the shape of the pendulum's networks: the last hidden
//! layer followed by one or two heads of one output each (`Mlp::fused_heads`). Each output sees
//! its terms in the same order as the unfused kernels of `kernels.rs` (so the numbers are the `fma` level's
//! as before); what changes is that a block of hidden units is used while it is in registers.

use super::activation::{relu, relu6, Activation};
#[cfg(target_arch = "x86_64")]
use super::fused;
use super::kernels::{madd, BLOCK};
use super::scalar::{c, Scalar};

/// The activations the fused intrinsics cover (tanh runs the generic code).
#[cfg(target_arch = "x86_64")]
#[inline(always)]
fn fused_relu(act: Activation) -> Option<fused::Relu> {
    match act {
        Activation::Relu6 => Some(fused::Relu::Six),
        Activation::Relu => Some(fused::Relu::Plain),
        Activation::Tanh => None,
    }
}

/// Lanes of a head accumulator: one AVX2 register of `f32` (the order of `dot`'s 8 sums).
const LANES: usize = 8;

/// Σ v in order from zero (a head's bias gradient, as `linear_backward_params` sums it).
#[inline(always)]
pub(super) fn sum_in_order<T: Scalar>(v: &[T]) -> T {
    let mut s = T::zero();
    for &x in v {
        s = s + x;
    }
    s
}

/// Rows of x (`[m][in]`) through the last hidden layer (W `[in][h]`, b), writing z and
/// a = f(z) (`[m][h]`), and the K one-output heads' dot products Σ_o a[o]·hw[k][o] per row,
/// handed to `store(row, dots)` (the caller adds the biases).
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn fused_rows<T: Scalar, const K: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    in_dim: usize,
    m: usize,
    z: &mut [T],
    a: &mut [T],
    hw: [&[T]; K],
    act: Activation,
    mut store: impl FnMut(usize, [T; K]),
) {
    // Sizes from the row count, not from divisions: an integer division (and `chunks_exact`
    // zipped, which divides for its length) costs tens of cycles on the acting path.
    let h = b.len();
    assert!(x.len() == m * in_dim && z.len() == m * h && a.len() == m * h);
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(w), Some(b), Some(x), Some(z), Some(a)) = (
        fused_relu(act),
        T::as_f32(w),
        T::as_f32(b),
        T::as_f32(x),
        T::as_f32_mut(z),
        T::as_f32_mut(a),
    ) {
        let hw: [&[f32]; K] = std::array::from_fn(|k| T::as_f32(hw[k]).expect("f32"));
        // Several rows (a worker's environments, a batch): blocks of rows share each block of
        // units' loads, and their head sums are independent chains (same numbers row for row).
        let mut row = 0;
        macro_rules! row_blocks {
            ($ni:literal, $r:expr) => {
                while row + $r <= m {
                    let (xr, zr, ar) = (
                        &x[row * $ni..(row + $r) * $ni],
                        &mut z[row * h..(row + $r) * h],
                        &mut a[row * h..(row + $r) * h],
                    );
                    // SAFETY: the fused kernels run at the `fma` level only (AVX2 + FMA).
                    let dots = unsafe {
                        match r {
                            fused::Relu::Six => {
                                fused::forward_rows::<K, $ni, $r, true>(w, b, xr, zr, ar, &hw)
                            }
                            fused::Relu::Plain => {
                                fused::forward_rows::<K, $ni, $r, false>(w, b, xr, zr, ar, &hw)
                            }
                        }
                    };
                    for (j, d) in dots.into_iter().enumerate() {
                        store(row + j, d.map(|v| T::from_f64(v as f64)));
                    }
                    row += $r;
                }
            };
        }
        if m > 1 {
            // Rows per block: enough chains in flight, few enough registers (the critic's one
            // head: 4 rows; the actor's two: 2).
            match (in_dim, K) {
                (3, 1) => row_blocks!(3, 4),
                (3, _) => row_blocks!(3, 4),
                (1, 1) => row_blocks!(1, 4),
                (1, _) => row_blocks!(1, 2),
                (2, 1) => row_blocks!(2, 4),
                (2, _) => row_blocks!(2, 2),
                (4, 1) => row_blocks!(4, 4),
                (4, _) => row_blocks!(4, 2),
                _ => {}
            }
        }
        for row in row..m {
            let xr = &x[row * in_dim..(row + 1) * in_dim];
            let zr = &mut z[row * h..(row + 1) * h];
            let ar = &mut a[row * h..(row + 1) * h];
            // SAFETY: the fused kernels run at the `fma` level only, on a CPU with AVX2 + FMA.
            let dots = unsafe {
                match in_dim {
                    3 => fused::forward_row::<K, 3>(w, b, xr, zr, ar, &hw, r),
                    1 => fused::forward_row::<K, 1>(w, b, xr, zr, ar, &hw, r),
                    2 => fused::forward_row::<K, 2>(w, b, xr, zr, ar, &hw, r),
                    4 => fused::forward_row::<K, 4>(w, b, xr, zr, ar, &hw, r),
                    _ => fused::forward_row::<K, 0>(w, b, xr, zr, ar, &hw, r),
                }
            };
            store(row, dots.map(|v| T::from_f64(v as f64)));
        }
        return;
    }
    let rows = x
        .chunks_exact(in_dim)
        .zip(z.chunks_exact_mut(h))
        .zip(a.chunks_exact_mut(h));
    for (r, ((xr, zr), ar)) in rows.enumerate() {
        let dots = match act {
            Activation::Relu6 => fused_row::<T, K>(w, b, xr, zr, ar, &hw, relu6),
            Activation::Relu => fused_row::<T, K>(w, b, xr, zr, ar, &hw, relu),
            Activation::Tanh => fused_row::<T, K>(w, b, xr, zr, ar, &hw, T::tanh_fast),
        };
        store(r, dots);
    }
}

/// One row of [`fused_rows`]: units by blocks of `BLOCK`, then `LANES`, then one.
#[inline(always)]
fn fused_row<T: Scalar, const K: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    z: &mut [T],
    a: &mut [T],
    hw: &[&[T]; K],
    f: impl Fn(T) -> T + Copy,
) -> [T; K] {
    let h = b.len();
    let mut acc = [[T::zero(); LANES]; K];
    let mut o = 0;
    while o + BLOCK <= h {
        fused_block::<T, K, BLOCK>(w, b, x, z, a, hw, f, o, &mut acc);
        o += BLOCK;
    }
    while o + LANES <= h {
        fused_block::<T, K, LANES>(w, b, x, z, a, hw, f, o, &mut acc);
        o += LANES;
    }
    let mut tail = [T::zero(); K];
    while o < h {
        let mut zv = b[o];
        for (&xi, wr) in x.iter().zip(w.chunks_exact(h)) {
            zv = madd::<T, true>(zv, xi, wr[o]);
        }
        z[o] = zv;
        let av = f(zv);
        a[o] = av;
        for k in 0..K {
            tail[k] = madd::<T, true>(tail[k], av, hw[k][o]);
        }
        o += 1;
    }
    let mut dots = [T::zero(); K];
    for k in 0..K {
        let s = &acc[k];
        dots[k] = ((s[0] + s[4]) + (s[1] + s[5])) + ((s[2] + s[6]) + (s[3] + s[7])) + tail[k];
    }
    dots
}

/// Units `o..o + B` (B a multiple of `LANES`) of [`fused_row`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_block<T: Scalar, const K: usize, const B: usize>(
    w: &[T],
    b: &[T],
    x: &[T],
    z: &mut [T],
    a: &mut [T],
    hw: &[&[T]; K],
    f: impl Fn(T) -> T,
    o: usize,
    acc: &mut [[T; LANES]; K],
) {
    let h = b.len();
    let mut zb = [T::zero(); B];
    zb.copy_from_slice(&b[o..o + B]);
    for (&xi, wr) in x.iter().zip(w.chunks_exact(h)) {
        let wr = &wr[o..o + B];
        for j in 0..B {
            zb[j] = madd::<T, true>(zb[j], xi, wr[j]);
        }
    }
    z[o..o + B].copy_from_slice(&zb);
    let mut ab = [T::zero(); B];
    for j in 0..B {
        ab[j] = f(zb[j]);
    }
    a[o..o + B].copy_from_slice(&ab);
    for k in 0..K {
        let wk = &hw[k][o..o + B];
        for c in 0..B / LANES {
            for j in 0..LANES {
                acc[k][j] = madd::<T, true>(acc[k][j], ab[c * LANES + j], wk[c * LANES + j]);
            }
        }
    }
}

/// The backward pass of K one-output heads on the last hidden layer (a, z `[n][h]`), fused:
/// gw[k][o] += Σ_s d[k][s]·a[s][o] (the heads' weight gradients), and the layer's delta
/// delta[s][o] = (Σ_k d[k][s]·hw[k][o])·f'(z[s][o]), *assigned* (no zero-fill first).
#[inline(always)]
pub(super) fn fused_backward_heads<T: Scalar, const K: usize>(
    mut gw: [&mut [T]; K],
    hw: [&[T]; K],
    d: [&[T]; K],
    a: &[T],
    z: &[T],
    delta: &mut [T],
    act: Activation,
) {
    let h = hw[0].len();
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(a), Some(z), Some(delta)) = (
        fused_relu(act),
        T::as_f32(a),
        T::as_f32(z),
        T::as_f32_mut(delta),
    ) {
        let mut gw: [&mut [f32]; K] = gw.map(|g| T::as_f32_mut(g).expect("f32"));
        let hw: [&[f32]; K] = hw.map(|v| T::as_f32(v).expect("f32"));
        let d: [&[f32]; K] = d.map(|v| T::as_f32(v).expect("f32"));
        // SAFETY: the fused kernels run at the `fma` level only, on a CPU with AVX2 + FMA.
        unsafe { fused::backward_heads::<K>(&mut gw, &hw, &d, a, z, delta, r) };
        return;
    }
    let mut o = 0;
    while o + BACK_BLOCK <= h {
        fused_backward_block::<T, K, BACK_BLOCK>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += BACK_BLOCK;
    }
    while o + LANES <= h {
        fused_backward_block::<T, K, LANES>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += LANES;
    }
    while o < h {
        fused_backward_block::<T, K, 1>(&mut gw, &hw, &d, a, z, delta, act, o, h);
        o += 1;
    }
}

/// The backward pass of a one-hidden-layer network (input `[n][in_dim]` → `h` units → `heads`
/// one-output heads) as one intrinsics kernel ([`fused::backward_one_layer`]): the heads' and
/// the hidden layer's gradients, added into `g_hidden` (the layer's weight then bias) and
/// `g_heads` (each head's weight then bias), without storing the hidden delta. The same numbers
/// as [`fused_backward_heads`] then `linear_backward_params`. Returns false, doing nothing,
/// where it does not apply: not `f32`, tanh, one hidden unit, or more than 4 inputs.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
pub(super) fn fused_backward_one_layer<'p, T: Scalar>(
    in_dim: usize,
    h: usize,
    heads: usize,
    g_hidden: &mut [T],
    g_heads: &mut [T],
    hw: impl Fn(usize) -> &'p [T],
    d: &[&[T]],
    x: &[T],
    z: &[T],
    a: &[T],
    act: Activation,
) -> bool {
    #[cfg(target_arch = "x86_64")]
    if let (Some(r), Some(gh), Some(gx), Some(x), Some(z), Some(a), true) = (
        fused_relu(act),
        T::as_f32_mut(g_hidden),
        T::as_f32_mut(g_heads),
        T::as_f32(x),
        T::as_f32(z),
        T::as_f32(a),
        h > 1 && (1..=4).contains(&in_dim),
    ) {
        let (gw, gb) = gh[..(in_dim + 1) * h].split_at_mut(in_dim * h);
        let hwf = |k: usize| T::as_f32(hw(k)).expect("f32");
        let df = |k: usize| T::as_f32(d[k]).expect("f32");
        macro_rules! run {
            ($k:literal, $gwh:expr, $hw:expr, $d:expr) => {
                // SAFETY: the fused kernels run at the `fma` level only (AVX2 + FMA).
                unsafe {
                    use fused::{backward_one_layer as one, Relu::Six};
                    let (g, w, d) = ($gwh, $hw, $d);
                    match (in_dim, r == Six) {
                        (3, true) => one::<$k, 3, true>(g, w, d, x, z, a, gw, gb),
                        (3, false) => one::<$k, 3, false>(g, w, d, x, z, a, gw, gb),
                        (1, true) => one::<$k, 1, true>(g, w, d, x, z, a, gw, gb),
                        (1, false) => one::<$k, 1, false>(g, w, d, x, z, a, gw, gb),
                        (2, true) => one::<$k, 2, true>(g, w, d, x, z, a, gw, gb),
                        (2, false) => one::<$k, 2, false>(g, w, d, x, z, a, gw, gb),
                        (_, true) => one::<$k, 4, true>(g, w, d, x, z, a, gw, gb),
                        (_, false) => one::<$k, 4, false>(g, w, d, x, z, a, gw, gb),
                    }
                }
            };
        }
        // Head k's weight and bias are `h + 1` values, the heads one after the other.
        if heads == 1 {
            let (gw0, gb0) = gx[..h + 1].split_at_mut(h);
            gb0[0] += sum_in_order(df(0));
            run!(1, &mut [gw0], &[hwf(0)], &[df(0)]);
        } else {
            let (g0, g1) = gx[..2 * (h + 1)].split_at_mut(h + 1);
            let (gw0, gb0) = g0.split_at_mut(h);
            let (gw1, gb1) = g1.split_at_mut(h);
            gb0[0] += sum_in_order(df(0));
            gb1[0] += sum_in_order(df(1));
            run!(2, &mut [gw0, gw1], &[hwf(0), hwf(1)], &[df(0), df(1)]);
        }
        return true;
    }
    false
}

/// Units of the fused backward pass per block: two AVX2 registers of `f32`.
const BACK_BLOCK: usize = 16;

/// Units `o..o + B` of [`fused_backward_heads`].
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn fused_backward_block<T: Scalar, const K: usize, const B: usize>(
    gw: &mut [&mut [T]; K],
    hw: &[&[T]; K],
    d: &[&[T]; K],
    a: &[T],
    z: &[T],
    delta: &mut [T],
    act: Activation,
    o: usize,
    h: usize,
) {
    for k in 0..K {
        let mut acc = [T::zero(); B];
        acc.copy_from_slice(&gw[k][o..o + B]);
        for (ar, &dv) in a.chunks_exact(h).zip(d[k]) {
            let ar = &ar[o..o + B];
            for j in 0..B {
                acc[j] = madd::<T, true>(acc[j], dv, ar[j]);
            }
        }
        gw[k][o..o + B].copy_from_slice(&acc);
    }
    let mut wk = [[T::zero(); B]; K];
    for k in 0..K {
        wk[k].copy_from_slice(&hw[k][o..o + B]);
    }
    let rows = delta
        .chunks_exact_mut(h)
        .zip(z.chunks_exact(h))
        .zip(a.chunks_exact(h));
    for (s, ((dr, zr), ar)) in rows.enumerate() {
        let mut dl = [T::zero(); B];
        for k in 0..K {
            let dv = d[k][s];
            for j in 0..B {
                dl[j] = madd::<T, true>(dl[j], dv, wk[k][j]);
            }
        }
        let (zr, ar) = (&zr[o..o + B], &ar[o..o + B]);
        let dr = &mut dr[o..o + B];
        match act {
            Activation::Relu6 => {
                let six: T = c(6.0);
                for j in 0..B {
                    dr[j] = dl[j].keep_or_zero(zr[j] > T::zero() && zr[j] < six);
                }
            }
            Activation::Relu => {
                for j in 0..B {
                    dr[j] = dl[j].keep_or_zero(zr[j] > T::zero());
                }
            }
            Activation::Tanh => {
                for j in 0..B {
                    dr[j] = dl[j] * (T::one() - ar[j] * ar[j]);
                }
            }
        }
    }
}
