//! The intrinsics against the generic kernels of `kernels.rs` (called with `F = true`, where
//! `mul_add` is the correctly rounded libm `fmaf`, the same numbers as the instruction), bit
//! for bit, on sizes that exercise every block (32, 16, 8, the partial vector).

use super::*;
use crate::nn::activation::{relu, relu6, Activation};
use crate::nn::kernels::{dot, linear_backward_input};

/// A deterministic stream of values in [−2, 2), with exact zeros and values near the ReLU6
/// kinks mixed in.
fn values(len: usize, seed: u64) -> Vec<f32> {
    let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|i| {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            match i % 11 {
                3 => 0.0,
                7 => 6.0,
                _ => ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0,
            }
        })
        .collect()
}

fn cpu_has_fma() -> bool {
    is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn forward_row_equals_the_generic_kernels() {
    if !cpu_has_fma() {
        return;
    }
    for h in [1, 5, 8, 13, 16, 37, 100, 200] {
        for n_in in [1, 3, 5] {
            for act in [Relu::Six, Relu::Plain] {
                let w = values(n_in * h, (h * 31 + n_in) as u64);
                let b = values(h, h as u64 + 7);
                // Large inputs so that some units pass 6.
                let x: Vec<f32> = values(n_in, n_in as u64).iter().map(|v| 3.0 * v).collect();
                let (w0, w1) = (values(h, 3), values(h, 4));
                let (mut z, mut a) = (vec![0.0; h], vec![0.0; h]);
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                let got = unsafe {
                    match n_in {
                        3 => forward_row::<2, 3>(&w, &b, &x, &mut z, &mut a, &[&w0, &w1], act),
                        _ => forward_row::<2, 0>(&w, &b, &x, &mut z, &mut a, &[&w0, &w1], act),
                    }
                };
                let mut zr = b.clone();
                for (o, zo) in zr.iter_mut().enumerate() {
                    for (i, &xi) in x.iter().enumerate() {
                        *zo = xi.mul_add(w[i * h + o], *zo);
                    }
                }
                let ar: Vec<f32> = zr
                    .iter()
                    .map(|&v| if act == Relu::Six { relu6(v) } else { relu(v) })
                    .collect();
                let want = [dot::<f32, true>(&ar, &w0), dot::<f32, true>(&ar, &w1)];
                let what = format!("h {h}, inputs {n_in}");
                assert_eq!(bits(&z), bits(&zr), "z, {what}");
                assert_eq!(bits(&a), bits(&ar), "a, {what}");
                assert_eq!(bits(&got), bits(&want), "head dots, {what}");
            }
        }
    }
}

#[test]
fn backward_heads_equal_the_generic_kernels() {
    if !cpu_has_fma() {
        return;
    }
    for h in [1, 5, 8, 13, 16, 37, 100, 200] {
        for n in [1, 3, 10] {
            for (act, activation) in [
                (Relu::Six, Activation::Relu6),
                (Relu::Plain, Activation::Relu),
            ] {
                let z: Vec<f32> = values(n * h, h as u64 + 1)
                    .iter()
                    .map(|v| 4.0 * v)
                    .collect();
                let a: Vec<f32> = z.iter().map(|&v| relu6(v)).collect();
                let (w0, w1) = (values(h, 5), values(h, 6));
                let (d0, d1) = (values(n, 8), values(n, 9));
                let (g0, g1) = (values(h, 10), values(h, 11));
                let (mut gw0, mut gw1) = (g0.clone(), g1.clone());
                let mut delta = vec![f32::NAN; n * h];
                // SAFETY: the CPU has AVX2 and FMA (checked above).
                unsafe {
                    backward_heads::<2>(
                        &mut [&mut gw0, &mut gw1],
                        &[&w0, &w1],
                        &[&d0, &d1],
                        &a,
                        &z,
                        &mut delta,
                        act,
                    )
                };
                let want_gw = |g: &[f32], d: &[f32]| -> Vec<f32> {
                    (0..h)
                        .map(|o| (0..n).fold(g[o], |acc, s| d[s].mul_add(a[s * h + o], acc)))
                        .collect()
                };
                let mut want_delta = vec![0.0f32; n * h];
                linear_backward_input::<f32, true>(&w0, &d0, &mut want_delta, h, 1);
                linear_backward_input::<f32, true>(&w1, &d1, &mut want_delta, h, 1);
                activation.mul_derivative_slice(&z, &a, &mut want_delta);
                let what = format!("h {h}, n {n}");
                assert_eq!(bits(&gw0), bits(&want_gw(&g0, &d0)), "head 0, {what}");
                assert_eq!(bits(&gw1), bits(&want_gw(&g1, &d1)), "head 1, {what}");
                assert_eq!(bits(&delta), bits(&want_delta), "delta, {what}");
            }
        }
    }
}

#[test]
fn forward_rows_equal_forward_row_row_for_row() {
    if !cpu_has_fma() {
        return;
    }
    fn check<const K: usize, const NI: usize, const R: usize>(h: usize, act: Relu) {
        let w = values(NI * h, (h * 7 + NI) as u64);
        let b = values(h, h as u64 + 3);
        let x: Vec<f32> = values(R * NI, (R * 5 + NI) as u64)
            .iter()
            .map(|v| 3.0 * v)
            .collect();
        let heads: Vec<Vec<f32>> = (0..K).map(|k| values(h, 20 + k as u64)).collect();
        let hw: [&[f32]; K] = std::array::from_fn(|k| &heads[k][..]);
        let (mut z, mut a) = (vec![f32::NAN; R * h], vec![f32::NAN; R * h]);
        // SAFETY: the CPU has AVX2 and FMA (checked by the caller).
        let got = unsafe {
            match act {
                Relu::Six => forward_rows::<K, NI, R, true>(&w, &b, &x, &mut z, &mut a, &hw),
                Relu::Plain => forward_rows::<K, NI, R, false>(&w, &b, &x, &mut z, &mut a, &hw),
            }
        };
        for r in 0..R {
            let (mut zr, mut ar) = (vec![0.0; h], vec![0.0; h]);
            // SAFETY: as above.
            let want = unsafe {
                forward_row::<K, NI>(&w, &b, &x[r * NI..(r + 1) * NI], &mut zr, &mut ar, &hw, act)
            };
            let what = format!("h {h}, inputs {NI}, row {r} of {R}");
            assert_eq!(bits(&z[r * h..(r + 1) * h]), bits(&zr), "z, {what}");
            assert_eq!(bits(&a[r * h..(r + 1) * h]), bits(&ar), "a, {what}");
            assert_eq!(bits(&got[r]), bits(&want), "head dots, {what}");
        }
    }
    for h in [1, 5, 8, 13, 16, 37, 100, 200] {
        for act in [Relu::Six, Relu::Plain] {
            check::<2, 3, 2>(h, act);
            check::<1, 3, 4>(h, act);
            check::<2, 1, 3>(h, act);
            check::<1, 4, 2>(h, act);
            check::<2, 2, 1>(h, act);
        }
    }
}

#[test]
fn backward_one_layer_equals_backward_heads_then_backward_params() {
    if !cpu_has_fma() {
        return;
    }
    fn check<const K: usize, const NI: usize>(h: usize, n: usize, act: Relu) {
        let x = values(n * NI, (n + NI) as u64);
        let z: Vec<f32> = values(n * h, h as u64 + 1)
            .iter()
            .map(|v| 4.0 * v)
            .collect();
        let a: Vec<f32> = z
            .iter()
            .map(|&v| if act == Relu::Six { relu6(v) } else { relu(v) })
            .collect();
        let heads: Vec<Vec<f32>> = (0..K).map(|k| values(h, 5 + k as u64)).collect();
        let hw: [&[f32]; K] = std::array::from_fn(|k| &heads[k][..]);
        let ds: Vec<Vec<f32>> = (0..K).map(|k| values(n, 8 + k as u64)).collect();
        let d: [&[f32]; K] = std::array::from_fn(|k| &ds[k][..]);
        let gh0: Vec<Vec<f32>> = (0..K).map(|k| values(h, 10 + k as u64)).collect();
        let (gw0, gb0) = (values(NI * h, 14), values(h, 15));
        // The new kernel.
        let mut gh = gh0.clone();
        let (mut gw, mut gb) = (gw0.clone(), gb0.clone());
        {
            let mut ghr: Vec<&mut [f32]> = gh.iter_mut().map(|v| &mut v[..]).collect();
            let mut ghr: [&mut [f32]; K] = std::array::from_fn(|_| ghr.remove(0));
            // SAFETY: the CPU has AVX2 and FMA (checked by the caller).
            unsafe {
                match act {
                    Relu::Six => backward_one_layer::<K, NI, true>(
                        &mut ghr, &hw, &d, &x, &z, &a, &mut gw, &mut gb,
                    ),
                    Relu::Plain => backward_one_layer::<K, NI, false>(
                        &mut ghr, &hw, &d, &x, &z, &a, &mut gw, &mut gb,
                    ),
                }
            };
        }
        // The two kernels it replaces.
        let mut want_gh = gh0.clone();
        let (mut want_gw, mut want_gb) = (gw0.clone(), gb0.clone());
        let mut delta = vec![f32::NAN; n * h];
        {
            let mut ghr: Vec<&mut [f32]> = want_gh.iter_mut().map(|v| &mut v[..]).collect();
            let mut ghr: [&mut [f32]; K] = std::array::from_fn(|_| ghr.remove(0));
            // SAFETY: as above.
            unsafe {
                backward_heads::<K>(&mut ghr, &hw, &d, &a, &z, &mut delta, act);
                backward_params(&mut want_gw, &mut want_gb, &x, &delta, NI, h);
            }
        }
        let what = format!("h {h}, n {n}, inputs {NI}, heads {K}");
        for k in 0..K {
            assert_eq!(bits(&gh[k]), bits(&want_gh[k]), "head {k}, {what}");
        }
        assert_eq!(bits(&gb), bits(&want_gb), "bias, {what}");
        assert_eq!(bits(&gw), bits(&want_gw), "weights, {what}");
    }
    for h in [2, 5, 8, 13, 16, 37, 100, 200] {
        for n in [1, 3, 10, 80] {
            for act in [Relu::Six, Relu::Plain] {
                check::<2, 3>(h, n, act);
                check::<1, 3>(h, n, act);
                check::<2, 1>(h, n, act);
                check::<1, 4>(h, n, act);
                check::<2, 2>(h, n, act);
            }
        }
    }
}

#[test]
fn backward_params_equal_the_generic_kernels() {
    if !cpu_has_fma() {
        return;
    }
    for out_dim in [1, 5, 8, 13, 37, 100, 200] {
        for (in_dim, n) in [(1, 1), (3, 10), (5, 3)] {
            let x = values(n * in_dim, 12);
            let d = values(n * out_dim, 13);
            let (gw0, gb0) = (values(in_dim * out_dim, 14), values(out_dim, 15));
            let (mut gw, mut gb) = (gw0.clone(), gb0.clone());
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            unsafe { backward_params(&mut gw, &mut gb, &x, &d, in_dim, out_dim) };
            let want_gb: Vec<f32> = (0..out_dim)
                .map(|o| (0..n).fold(gb0[o], |acc, s| acc + d[s * out_dim + o]))
                .collect();
            let want_gw: Vec<f32> = (0..in_dim * out_dim)
                .map(|io| {
                    let (i, o) = (io / out_dim, io % out_dim);
                    (0..n).fold(gw0[io], |acc, s| {
                        x[s * in_dim + i].mul_add(d[s * out_dim + o], acc)
                    })
                })
                .collect();
            let what = format!("out {out_dim}, in {in_dim}, n {n}");
            assert_eq!(bits(&gb), bits(&want_gb), "bias, {what}");
            assert_eq!(bits(&gw), bits(&want_gw), "weights, {what}");
        }
    }
}
