use dreamflow_core::kernels::{dense, KernelPath, Kernels, MatRef, Weights};
use std::time::Instant;
fn main() {
    for &(rows, cols) in &[
        (16usize, 256usize),
        (32, 256),
        (64, 256),
        (256, 256),
        (512, 512),
        (1024, 1024),
    ] {
        let w: Vec<f32> = (0..rows * cols).map(|i| (i % 7) as f32 * 0.01).collect();
        let x: Vec<f32> = (0..cols).map(|i| (i % 5) as f32 * 0.1).collect();
        let b = vec![0.0f32; rows];
        let mut y = vec![0.0f32; rows];
        let mut xq = vec![0i16; cols];
        for p in [KernelPath::Portable, KernelPath::Avx2, KernelPath::Avx512] {
            let k = Kernels::new(p).unwrap();
            let m = Weights::F32(MatRef::new(&w, rows, cols, cols).unwrap());
            let n = 20000;
            let t0 = Instant::now();
            for _ in 0..n {
                dense(k, &m, std::hint::black_box(&x), &b, &mut y, &mut xq).unwrap();
            }
            let dt = t0.elapsed().as_secs_f64() / n as f64;
            println!(
                "{rows}x{cols} {:?}: {:.2} us, {:.1} GMAC/s",
                p,
                dt * 1e6,
                (rows * cols) as f64 / dt / 1e9
            );
        }
    }
}
