use dreamflow_core::{Dtype, KernelPath, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel, InputGen};
use dreamflow_testkit::AlignedBuf;
use std::time::Instant;
fn main() {
    let model = FloatModel::seeded(paper_spec(1), 1);
    for dtype in [Dtype::F32, Dtype::F16, Dtype::I8] {
        let buf = AlignedBuf::new(&model.to_dfw(dtype));
        let file = WeightFile::parse(buf.bytes()).unwrap();
        for path in [KernelPath::Avx2, KernelPath::Avx512] {
            let mut p = Box::new(Policy::with_path(&file, path).unwrap());
            let mut g = InputGen::new(1);
            let map = g.height_map(600, 0.2);
            let hist = g.obs(140);
            let (mut z, mut c, mut zh, mut a) =
                (vec![0.0; 128], vec![0.0; 32], vec![0.0; 128], [0.0; 3]);
            let n = 3000;
            let mut t = [0f64; 4];
            for _ in 0..n {
                let t0 = Instant::now();
                p.encode(&map, &mut z).unwrap();
                let t1 = Instant::now();
                p.context(&hist, &mut c).unwrap();
                let t2 = Instant::now();
                p.predict(&c, &z, &mut zh).unwrap();
                let t3 = Instant::now();
                p.act(&c, &z, &zh, &mut a).unwrap();
                let t4 = Instant::now();
                t[0] += (t1 - t0).as_secs_f64();
                t[1] += (t2 - t1).as_secs_f64();
                t[2] += (t3 - t2).as_secs_f64();
                t[3] += (t4 - t3).as_secs_f64();
            }
            println!(
                "{:?} {:?}: encode {:.1} context {:.1} predict {:.1} act {:.1} us",
                dtype,
                path,
                t[0] / n as f64 * 1e6,
                t[1] / n as f64 * 1e6,
                t[2] / n as f64 * 1e6,
                t[3] / n as f64 * 1e6
            );
        }
    }
}
