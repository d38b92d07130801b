//! SiLU and ELU on a layer's outputs, side by side: the plain twin
//! (`activation::apply`, as the compiler vectorizes it for the path's
//! instruction set) against the path's own kernel (`kernels::activate`:
//! on AVX2 the interleaved `kernels/activation_avx2.rs`, on AVX-512 the
//! shorter sequences of `kernels/activation_avx512.rs`), in alternating
//! rounds in one process, pinned to CPU 1. For each path this CPU has,
//! prints the median ns per call and per vector of each and their ratio,
//! after checking that both give the same bits. A call's time includes
//! refilling the 256 inputs (a 1 KiB copy, the same for both).
//!
//! `cargo run --release -p dreamflow-bench --example activation_loop [-- rounds]`

#[cfg(target_arch = "x86_64")]
fn main() {
    use dreamflow_bench::pin_to_cpu;
    use dreamflow_core::kernels::{activate, activation, Kernels};
    use dreamflow_core::{Activation, KernelPath};
    use std::hint::black_box;
    use std::time::Instant;

    /// The plain twin compiled for AVX2.
    #[target_feature(enable = "avx2,fma,f16c")]
    unsafe fn plain_avx2(act: Activation, v: &mut [f32]) {
        activation::apply(act, v)
    }

    /// The plain twin compiled for AVX-512.
    #[target_feature(enable = "avx512f,avx512bw,avx2,fma,f16c")]
    unsafe fn plain_avx512(act: Activation, v: &mut [f32]) {
        activation::apply(act, v)
    }

    let rounds: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(20usize)
        .max(1);
    pin_to_cpu(1);
    // A layer's worth of pre-activations in [-6.5, 6.5].
    let base: Vec<f32> = (0..256)
        .map(|i| ((i * 37 % 101) as f32 - 50.0) * 0.13)
        .collect();
    let calls = 20_000;
    type Plain = unsafe fn(Activation, &mut [f32]);
    let paths: [(KernelPath, Plain, usize, &str); 2] = [
        (KernelPath::Avx2, plain_avx2, 8, "interleaved"),
        (KernelPath::Avx512, plain_avx512, 16, "shorter"),
    ];
    for (path, plain, lanes, name) in paths {
        let Some(k) = Kernels::new(path) else {
            eprintln!("SKIP {path:?}: this CPU does not run it");
            continue;
        };
        for act in [Activation::Silu, Activation::Elu] {
            let (mut a, mut b) = (base.clone(), base.clone());
            // SAFETY: `Kernels::new` checked the path's instruction set.
            unsafe { plain(act, &mut a) };
            activate(k, act, &mut b);
            assert!(
                a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
                "{path:?} {act:?}: the kernels differ"
            );
            let mut times = [Vec::new(), Vec::new()];
            let mut v = base.clone();
            for _ in 0..rounds {
                for (which, t) in times.iter_mut().enumerate() {
                    let start = Instant::now();
                    for _ in 0..calls {
                        v.copy_from_slice(&base);
                        if which == 0 {
                            // SAFETY: as above.
                            unsafe { plain(act, black_box(&mut v)) };
                        } else {
                            activate(k, act, black_box(&mut v));
                        }
                    }
                    t.push(start.elapsed().as_secs_f64() * 1e9 / calls as f64);
                }
            }
            let median = |t: &mut Vec<f64>| {
                t.sort_by(f64::total_cmp);
                t[t.len() / 2]
            };
            let (p, i) = (median(&mut times[0]), median(&mut times[1]));
            let vectors = base.len() as f64 / lanes as f64;
            println!(
                "{path:?} {act:?}, {} lanes: plain {p:.1} ns ({:.2} ns a vector), {name} {i:.1} ns ({:.2} ns a vector): {:.2}x",
                base.len(),
                p / vectors,
                i / vectors,
                p / i
            );
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
fn main() {
    eprintln!("SKIP activation_loop: the path kernels compared here are x86-64 only");
}
