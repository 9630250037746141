//! Times one fused Adam + soft-target step over `n` weights (default: the 82,000 of the
//! 4-400-200-2 network of Fig 3.4), two ways, both compiled for AVX2 + FMA:
//! - `exact`: the crate's formula (`src/nn/adam.rs`, PyTorch's order), a correctly rounded
//!   square root and division per weight;
//! - `approx`: the usual fast-math replacement, `√v ≈ v · rsqrt(v)` and `1/x ≈ rcp(x)`, each
//!   refined by one Newton step, with fused multiply-adds (≈ 1e-4 relative error in the step).
//!
//! Usage: `cargo run --release -- [n] [reps]` in this folder; prints µs per step and the ratio.

use std::arch::x86_64::*;
use std::time::Instant;

const B1: f32 = 0.9;
const B2: f32 = 0.999;
const STEP: f32 = 1e-3;
const EPS: f32 = 1e-8;
const TAU: f32 = 0.01;

#[target_feature(enable = "avx2,fma")]
fn exact(w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: &mut [f32]) {
    for i in 0..w.len() {
        m[i] = B1 * m[i] + (1.0 - B1) * g[i];
        v[i] = B2 * v[i] + (1.0 - B2) * g[i] * g[i];
        w[i] -= STEP * m[i] / (v[i].sqrt() + EPS);
        t[i] += TAU * (w[i] - t[i]);
    }
}

#[target_feature(enable = "avx2,fma")]
fn approx(w: &mut [f32], g: &[f32], m: &mut [f32], v: &mut [f32], t: &mut [f32]) {
    let c = _mm256_set1_ps;
    let n8 = w.len() / 8 * 8;
    for i in (0..n8).step_by(8) {
        // SAFETY: i + 8 <= len for every slice (all have w's length).
        unsafe {
            let gi = _mm256_loadu_ps(g.as_ptr().add(i));
            let mi = _mm256_fmadd_ps(
                c(B1),
                _mm256_loadu_ps(m.as_ptr().add(i)),
                _mm256_mul_ps(c(1.0 - B1), gi),
            );
            let g2 = _mm256_mul_ps(_mm256_mul_ps(c(1.0 - B2), gi), gi);
            let vi = _mm256_fmadd_ps(c(B2), _mm256_loadu_ps(v.as_ptr().add(i)), g2);
            _mm256_storeu_ps(m.as_mut_ptr().add(i), mi);
            _mm256_storeu_ps(v.as_mut_ptr().add(i), vi);
            let vm = _mm256_max_ps(vi, c(1e-30));
            let r = _mm256_rsqrt_ps(vm);
            let r = _mm256_mul_ps(
                _mm256_mul_ps(c(0.5), r),
                _mm256_fnmadd_ps(_mm256_mul_ps(vm, r), r, c(3.0)),
            );
            let s = _mm256_add_ps(_mm256_mul_ps(vi, r), c(EPS));
            let q = _mm256_rcp_ps(s);
            let q = _mm256_mul_ps(q, _mm256_fnmadd_ps(s, q, c(2.0)));
            let wi = _mm256_fnmadd_ps(
                _mm256_mul_ps(c(STEP), mi),
                q,
                _mm256_loadu_ps(w.as_ptr().add(i)),
            );
            _mm256_storeu_ps(w.as_mut_ptr().add(i), wi);
            let ti = _mm256_loadu_ps(t.as_ptr().add(i));
            _mm256_storeu_ps(
                t.as_mut_ptr().add(i),
                _mm256_fmadd_ps(c(TAU), _mm256_sub_ps(wi, ti), ti),
            );
        }
    }
    let (w, g, m, v, t) = (
        &mut w[n8..],
        &g[n8..],
        &mut m[n8..],
        &mut v[n8..],
        &mut t[n8..],
    );
    exact(w, g, m, v, t);
}

type Step = unsafe fn(&mut [f32], &[f32], &mut [f32], &mut [f32], &mut [f32]);

fn main() {
    assert!(
        is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"),
        "needs AVX2 and FMA"
    );
    let mut args = std::env::args()
        .skip(1)
        .map(|a| a.parse::<usize>().expect("n and reps are integers"));
    let n = args.next().unwrap_or(82_000);
    let reps = args.next().unwrap_or(2_000);
    let g: Vec<f32> = (0..n).map(|i| (i as f32 * 0.37).sin() * 0.1).collect();
    let state = || {
        (
            vec![0.01f32; n],
            vec![0.0f32; n],
            vec![1e-4f32; n],
            vec![0.0f32; n],
        )
    };
    let mut sides = [state(), state()];
    for round in 0..3 {
        let mut us = [0.0; 2];
        for (k, f) in [exact as Step, approx as Step].into_iter().enumerate() {
            let (w, m, v, t) = &mut sides[k];
            let start = Instant::now();
            for _ in 0..reps {
                // SAFETY: AVX2 and FMA were checked at the start.
                unsafe { f(w, &g, m, v, t) };
            }
            us[k] = start.elapsed().as_secs_f64() / reps as f64 * 1e6;
        }
        let rel = sides[0]
            .0
            .iter()
            .zip(&sides[1].0)
            .map(|(a, b)| ((a - b) / a.abs().max(1e-6)).abs())
            .fold(0.0f32, f32::max);
        println!(
            "round {round}: n = {n}: exact {:.1} µs, approx {:.1} µs per step: approx is {:.2}× exact's speed (max relative difference in w so far {rel:.1e})",
            us[0],
            us[1],
            us[0] / us[1]
        );
    }
}
