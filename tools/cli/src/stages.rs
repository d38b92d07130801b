//! `dreamflow stages`: every stage of the runtime on golden inputs, each
//! from the golden inputs of that stage (so stages are checked one by one),
//! outputs written as safetensors (float32, same names and shapes as the
//! golden file of `model_export`), plus `z_hat_chained` and
//! `action_chained`: the stages chained on the runtime's own outputs, as a
//! tick runs them.

use dreamflow_core::{KernelPath, Policy, WeightFile};
use safetensors::tensor::{Dtype as StDtype, TensorView};
use safetensors::SafeTensors;
use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f32>,
}

impl Matrix {
    fn row(&self, i: usize) -> &[f32] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }
}

fn read(st: &SafeTensors<'_>, name: &str, cols: usize) -> Result<Matrix, String> {
    let t = st
        .tensor(name)
        .map_err(|e| format!("golden `{name}`: {e}"))?;
    if t.dtype() != StDtype::F32 {
        return Err(format!(
            "golden `{name}`: dtype {:?}, expected F32",
            t.dtype()
        ));
    }
    let data: Vec<f32> = t
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    let rows = t.shape().first().copied().unwrap_or(0);
    if rows == 0 || data.len() != rows * cols {
        return Err(format!(
            "golden `{name}`: shape {:?} does not hold rows of {cols}",
            t.shape()
        ));
    }
    Ok(Matrix { rows, cols, data })
}

/// Runs the stages and writes their outputs.
pub fn run(file: &Path, inputs: &Path, out: &Path, kernels: Option<String>) -> Result<(), String> {
    let buf = crate::files::read_weights(file)?;
    let wf = WeightFile::parse(buf.bytes()).map_err(|e| e.to_string())?;
    let path = match kernels {
        Some(n) => KernelPath::from_name(&n).ok_or(format!("unknown kernel path `{n}`"))?,
        None => KernelPath::detect(),
    };
    let mut arena = vec![0u8; Policy::arena_len_for(&wf, path).map_err(|e| e.to_string())?];
    let mut p = Box::new(Policy::with_arena(&wf, path, &mut arena).map_err(|e| e.to_string())?);
    let cfg = p.config().clone();
    let raw =
        crate::files::read_capped(inputs, crate::files::MAX_STAGE_INPUTS_BYTES, "stage inputs")?;
    let st = SafeTensors::deserialize(&raw).map_err(|e| format!("{}: {e}", inputs.display()))?;
    let (cells, d, h) = (cfg.map.cells(), cfg.obs_dim, cfg.history_len);
    let (ld, cd) = (cfg.latent_dim, cfg.context_dim);
    let map_raw = read(&st, "map_raw", cells)?;
    let obs_raw = read(&st, "obs_raw", d * h)?;
    let map = read(&st, "map", cells)?;
    let history = read(&st, "history", d * h)?;
    let z_e = read(&st, "z_e", ld)?;
    let c = read(&st, "c", cd)?;
    let z_hat = read(&st, "z_hat", ld)?;
    let n = map_raw.rows;
    for m in [&obs_raw, &map, &history, &z_e, &c, &z_hat] {
        if m.rows != n {
            return Err("golden tensors disagree on the number of cases".into());
        }
    }
    let mut outs: HashMap<&str, (usize, Vec<f32>)> = HashMap::new();
    let mut push = |name: &'static str, cols: usize, v: &[f32]| {
        outs.entry(name)
            .or_insert((cols, Vec::new()))
            .1
            .extend_from_slice(v);
    };
    let map_err = |e: dreamflow_core::StageError| e.to_string();
    let mut predict_us = Vec::with_capacity(n);
    for i in 0..n {
        let mut o = vec![0f32; cells];
        p.condition_map(map_raw.row(i), &mut o).map_err(map_err)?;
        push("map", cells, &o);
        let mut hist = vec![0f32; d * h];
        for (raw, dst) in obs_raw.row(i).chunks_exact(d).zip(hist.chunks_exact_mut(d)) {
            p.condition_obs(raw, dst).map_err(map_err)?;
        }
        push("history", d * h, &hist);
        let mut ze = vec![0f32; ld];
        p.encode(map.row(i), &mut ze).map_err(map_err)?;
        push("z_e", ld, &ze);
        let mut cc = vec![0f32; cd];
        p.context(history.row(i), &mut cc).map_err(map_err)?;
        push("c", cd, &cc);
        let mut v = vec![0f32; ld];
        p.predict(c.row(i), z_e.row(i), &mut v).map_err(map_err)?;
        push("z_hat", ld, &v);
        let mut a = [0f32; 3];
        p.act(c.row(i), z_e.row(i), z_hat.row(i), &mut a)
            .map_err(map_err)?;
        push("action", 3, &a);
        // Chained: every stage from the runtime's own previous outputs (the
        // z_e and c above), as in a tick (errors of the encoders propagate).
        let mut zh = vec![0f32; ld];
        let t0 = Instant::now();
        p.predict(&cc, &ze, &mut zh).map_err(map_err)?;
        predict_us.push(t0.elapsed().as_secs_f64() * 1e6);
        p.act(&cc, &ze, &zh, &mut a).map_err(map_err)?;
        push("z_hat_chained", ld, &zh);
        push("action_chained", 3, &a);
    }
    let bytes: Vec<(&str, Vec<u8>, Vec<usize>)> = outs
        .iter()
        .map(|(name, (cols, v))| {
            let b: Vec<u8> = v.iter().flat_map(|x| x.to_le_bytes()).collect();
            (*name, b, vec![n, *cols])
        })
        .collect();
    let views: Vec<(&str, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, b, shape)| {
            TensorView::new(StDtype::F32, shape.clone(), b)
                .map(|v| (*name, v))
                .map_err(|e| e.to_string())
        })
        .collect::<Result<_, _>>()?;
    let data = safetensors::serialize(views, &None).map_err(|e| e.to_string())?;
    crate::files::write_atomic(out, &data)?;
    println!(
        "{n} cases through every stage on {} kernels -> {}",
        p.kernel_path().name(),
        out.display()
    );
    predict_us.sort_by(f64::total_cmp);
    println!(
        "predict stage (CFM, K = {}): median {:.2} us, mean {:.2} us over {n} cases (one thread, {} kernels)",
        cfg.cfm_steps,
        predict_us[n / 2],
        predict_us.iter().sum::<f64>() / n as f64,
        p.kernel_path().name()
    );
    Ok(())
}
