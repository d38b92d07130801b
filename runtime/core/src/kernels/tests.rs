//! The kernel suite: one macro stamps the same property tests (random
//! shapes, strides and column offsets checked against the reference) and
//! named regression cases onto every kernel path. A path the CPU lacks is
//! skipped with a message, never silently passed.

use super::*;
use proptest::prelude::*;
use std::{vec, vec::Vec};

/// A random dense problem: a parent matrix and a column window into it.
#[derive(Debug, Clone)]
struct Problem {
    rows: usize,
    cols: usize,
    stride: usize,
    col_off: usize,
    w: Vec<f32>,
    x: Vec<f32>,
    b: Vec<f32>,
}

fn problem() -> impl Strategy<Value = Problem> {
    (1usize..70, 1usize..300, 0usize..40, 0usize..8).prop_flat_map(|(rows, cols, extra, off)| {
        let stride = cols + off + extra;
        (
            proptest::collection::vec(-2.0f32..2.0, rows * stride),
            proptest::collection::vec(-3.0f32..3.0, cols),
            proptest::collection::vec(-1.0f32..1.0, rows),
        )
            .prop_map(move |(w, x, b)| Problem {
                rows,
                cols,
                stride,
                col_off: off,
                w,
                x,
                b,
            })
    })
}

fn quantize_rows(p: &Problem) -> (Vec<i8>, Vec<f32>) {
    let mut q = vec![0i8; p.w.len()];
    let mut s = vec![0f32; p.rows];
    for j in 0..p.rows {
        let row = &p.w[j * p.stride..(j + 1) * p.stride];
        let m = row.iter().fold(0f32, |a, v| a.max(v.abs())).max(1e-12);
        s[j] = m / 127.0;
        for (i, v) in row.iter().enumerate() {
            q[j * p.stride + i] = (v / s[j]).round().clamp(-127.0, 127.0) as i8;
        }
    }
    (q, s)
}

fn view<'a, T>(d: &'a [T], p: &Problem) -> MatRef<'a, T> {
    MatRef::new(d, p.rows, p.stride, p.stride).unwrap()
}

fn run(path: KernelPath, w: &Weights<'_>, p: &Problem) -> Vec<f32> {
    let mut y = vec![f32::NAN; p.rows];
    let mut xq = vec![0i16; p.cols];
    dense(Kernels::new(path).unwrap(), w, &p.x, &p.b, &mut y, &mut xq).unwrap();
    y
}

/// Checks the float result of `path` against the reference within the
/// reordered-summation bound; int8 must match bit for bit.
fn check_all_dtypes(path: KernelPath, p: &Problem) {
    // f32
    let w32 = Weights::F32(
        MatRef::new(&p.w, p.rows, p.stride, p.stride)
            .unwrap()
            .columns(p.col_off, p.cols)
            .unwrap(),
    );
    let fast = run(path, &w32, p);
    let slow = run(KernelPath::Reference, &w32, p);
    for j in 0..p.rows {
        let abs_dot: f32 = (0..p.cols).map(|i| (w32.get(j, i) * p.x[i]).abs()).sum();
        let tol = float_tolerance(p.cols, abs_dot, p.b[j]);
        assert!(
            (fast[j] - slow[j]).abs() <= tol,
            "{path:?} f32 row {j}: {} vs {} (tol {tol})",
            fast[j],
            slow[j]
        );
    }
    // f16
    let h: Vec<f16> = p.w.iter().map(|&v| f16::from_f32(v)).collect();
    let w16 = Weights::F16(view(&h, p).columns(p.col_off, p.cols).unwrap());
    let fast = run(path, &w16, p);
    let slow = run(KernelPath::Reference, &w16, p);
    for j in 0..p.rows {
        let abs_dot: f32 = (0..p.cols).map(|i| (w16.get(j, i) * p.x[i]).abs()).sum();
        let tol = float_tolerance(p.cols, abs_dot, p.b[j]);
        assert!((fast[j] - slow[j]).abs() <= tol, "{path:?} f16 row {j}");
    }
    // int8
    let (q, s) = quantize_rows(p);
    let w8 = Weights::I8 {
        q: view(&q, p).columns(p.col_off, p.cols).unwrap(),
        scales: &s,
    };
    let fast = run(path, &w8, p);
    let slow = run(KernelPath::Reference, &w8, p);
    for j in 0..p.rows {
        assert_eq!(
            fast[j].to_bits(),
            slow[j].to_bits(),
            "{path:?} int8 row {j}"
        );
    }
    // int8 against exact dequantized math: the documented activation bound.
    let max_x = p.x.iter().fold(0f32, |a, v| a.max(v.abs()));
    let sx = max_x.max(quantize::MIN_RANGE) / quantize::Q_MAX;
    for j in 0..p.rows {
        let exact: f64 = (0..p.cols)
            .map(|i| w8.get(j, i) as f64 * p.x[i] as f64)
            .sum::<f64>()
            + p.b[j] as f64;
        let sum_q: f64 = (0..p.cols)
            .map(|i| (q[j * p.stride + p.col_off + i] as f64).abs())
            .sum();
        let bound = quantize::STEP_ERROR as f64 * sx as f64 * s[j] as f64 * sum_q
            + 1e-5 * exact.abs()
            + 1e-6;
        assert!(
            (fast[j] as f64 - exact).abs() <= bound,
            "{path:?} int8 row {j}: {} vs exact {exact} (bound {bound})",
            fast[j]
        );
    }
}

macro_rules! kernel_suite {
    ($mod_name:ident, $path:expr) => {
        mod $mod_name {
            use super::*;

            fn supported() -> bool {
                let ok = $path.is_supported();
                if !ok {
                    // CI lists the paths this machine must run (from its
                    // CPU flags), so a missing path fails there.
                    let required = std::env::var("DREAMFLOW_REQUIRE_KERNELS").unwrap_or_default();
                    assert!(
                        !required.split(',').any(|p| p.trim() == $path.name()),
                        "kernel path {:?} is required (DREAMFLOW_REQUIRE_KERNELS) but not detected",
                        $path
                    );
                    std::eprintln!("SKIP: kernel path {:?} not supported on this CPU", $path);
                }
                ok
            }

            proptest! {
                #![proptest_config(ProptestConfig::with_cases(64))]
                #[test]
                fn matches_reference(p in problem()) {
                    if supported() { check_all_dtypes($path, &p); }
                }
            }

            #[test]
            fn named_shapes() {
                if !supported() {
                    return;
                }
                // Paper shapes and awkward tails: 1 column (scalar tau),
                // 3 rows (the action head), 600 inputs (the height map).
                for (rows, cols) in [
                    (1, 1),
                    (3, 128),
                    (256, 1),
                    (256, 32),
                    (256, 600),
                    (5, 33),
                    (128, 256),
                ] {
                    let stride = cols + 3;
                    let n = rows * stride;
                    let p = Problem {
                        rows,
                        cols,
                        stride,
                        col_off: 2,
                        w: (0..n)
                            .map(|k| ((k * 7919 % 1000) as f32 / 500.0) - 1.0)
                            .collect(),
                        x: (0..cols)
                            .map(|k| ((k * 104729 % 997) as f32 / 300.0) - 1.6)
                            .collect(),
                        b: (0..rows).map(|k| k as f32 * 0.01).collect(),
                    };
                    check_all_dtypes($path, &p);
                }
            }
        }
    };
}

kernel_suite!(portable_path, KernelPath::Portable);
kernel_suite!(avx2_path, KernelPath::Avx2);
kernel_suite!(avx512_path, KernelPath::Avx512);
kernel_suite!(avx512_vnni_path, KernelPath::Avx512Vnni);
kernel_suite!(neon_path, KernelPath::Neon);

#[test]
fn reference_is_plain_math() {
    let w = [1.0f32, 2.0, 3.0, 4.0, 5.0, 6.0];
    let m = MatRef::new(&w, 2, 3, 3).unwrap();
    let mut y = [0.0; 2];
    reference::dense_f32(m, &[1.0, 1.0, 2.0], &[0.5, -0.5], &mut y);
    assert_eq!(y, [9.5, 20.5]);
}

#[test]
fn dense_refuses_short_slices() {
    let w = [0.0f32; 6];
    let m = Weights::F32(MatRef::new(&w, 2, 3, 3).unwrap());
    let mut y = [0.0; 2];
    let err = dense(
        Kernels::or_portable(KernelPath::Portable),
        &m,
        &[0.0; 2],
        &[0.0; 2],
        &mut y,
        &mut [],
    )
    .unwrap_err();
    assert_eq!(
        err,
        StageError::Length {
            what: "dense input",
            expected: 3,
            found: 2
        }
    );
}

#[test]
fn matref_rejects_out_of_bounds_views() {
    let w = [0.0f32; 10];
    assert!(MatRef::new(&w, 2, 5, 5).is_some());
    assert!(MatRef::new(&w, 2, 5, 6).is_none());
    assert!(MatRef::new(&w, 3, 4, 4).is_none());
    assert!(MatRef::new(&w, 2, 4, 5).unwrap().columns(1, 3).is_some());
    assert!(MatRef::new(&w, 2, 4, 5).unwrap().columns(1, 4).is_none());
}

#[test]
fn activations_are_bit_identical_on_every_path() {
    use crate::weight_file::layout::Activation::*;
    let x: Vec<f32> = (0..1000).map(|i| (i as f32 - 500.0) * 0.037).collect();
    for act in [Identity, Relu, Elu, Tanh, Silu] {
        let mut want = x.clone();
        activation::apply(act, &mut want);
        for path in KernelPath::ALL {
            if let Some(k) = Kernels::new(path) {
                let mut got = x.clone();
                activate(k, act, &mut got);
                let same = got
                    .iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "{act:?} on {path:?}");
            }
        }
    }
}
