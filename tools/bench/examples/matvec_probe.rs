//! Probe: one dense layer per dtype and path, hot in cache.
use dreamflow_core::kernels::{dense, KernelPath, Kernels, MatRef, Weights};
use half::f16;
use std::time::Instant;
fn main() {
    for &(rows, cols) in &[(64usize, 256usize), (256, 256), (256, 600)] {
        let w: Vec<f32> = (0..rows * cols).map(|i| (i % 7) as f32 * 0.01).collect();
        let h: Vec<f16> = w.iter().map(|&v| f16::from_f32(v)).collect();
        let q: Vec<i8> = (0..rows * cols).map(|i| (i % 7) as i8).collect();
        let s = vec![0.01f32; rows];
        let x: Vec<f32> = (0..cols).map(|i| (i % 5) as f32 * 0.1).collect();
        let b = vec![0.0f32; rows];
        let mut y = vec![0.0f32; rows];
        let mut xq = vec![0i16; cols];
        for p in [KernelPath::Avx2, KernelPath::Avx512, KernelPath::Avx512Vnni] {
            let k = Kernels::new(p).unwrap();
            for (name, m) in [
                (
                    "f32",
                    Weights::F32(MatRef::new(&w, rows, cols, cols).unwrap()),
                ),
                (
                    "f16",
                    Weights::F16(MatRef::new(&h, rows, cols, cols).unwrap()),
                ),
                (
                    "i8",
                    Weights::I8 {
                        q: MatRef::new(&q, rows, cols, cols).unwrap(),
                        scales: &s,
                    },
                ),
            ] {
                let n = 20000;
                let t0 = Instant::now();
                for _ in 0..n {
                    dense(k, &m, std::hint::black_box(&x), &b, &mut y, &mut xq).unwrap();
                }
                let dt = t0.elapsed().as_secs_f64() / n as f64;
                println!(
                    "{rows}x{cols} {name} {:?}: {:.2} us, {:.1} GMAC/s",
                    p,
                    dt * 1e6,
                    (rows * cols) as f64 / dt / 1e9
                );
            }
        }
    }
}
