//! Seeded test-fixture models: float weights drawn with SplitMix64 from a
//! fixed seed, uniform in `±1/sqrt(fan_in)` (PyTorch's default `Linear`
//! init). **These are test fixtures, not trained weights**: their model id
//! starts with `fixture-` and the header's trained flag is clear.

use crate::rng::SplitMix64;
use crate::writer::{write_dfw, ModelSpec, ObsTermSpec, TauSpec, Tensor, TensorData};
use dreamflow_core::{
    Activation, ActorInput, Dtype, MapConfig, MapGeometry, NetworkId, ObsTermKind, UnknownPolicy,
};
use half::f16;

/// The paper's sizes: map 30x20, latent 128, context 32, history 10 x 14,
/// CFM 3 layers of 256 hidden with scalar tau, K = 10, actor on `[c, z_hat]`.
pub fn paper_spec(seed: u64) -> ModelSpec {
    use Activation::*;
    ModelSpec {
        model_id: format!("fixture-paper-seed{seed}"),
        trained: false,
        latent_dim: 128,
        context_dim: 32,
        history_len: 10,
        cfm_steps: 10,
        tau: TauSpec::Scalar,
        actor_input: ActorInput::ContextPredicted,
        map: MapConfig::new(
            MapGeometry::LOCAL,
            UnknownPolicy::Fill(0.0),
            [-1.0, 1.0],
            1.0,
        ),
        action_scale: [1.0, 1.0, 1.0],
        obs_terms: vec![
            ObsTermSpec {
                kind: ObsTermKind::BaseLinVel,
                scale: 2.0,
                clip: 5.0,
            },
            ObsTermSpec {
                kind: ObsTermKind::BaseAngVel,
                scale: 0.25,
                clip: 5.0,
            },
            ObsTermSpec {
                kind: ObsTermKind::ProjectedGravity,
                scale: 1.0,
                clip: 5.0,
            },
            ObsTermSpec {
                kind: ObsTermKind::GoalPosition,
                scale: 0.2,
                clip: 5.0,
            },
            ObsTermSpec {
                kind: ObsTermKind::PreviousAction,
                scale: 1.0,
                clip: 5.0,
            },
        ],
        networks: [
            vec![(256, Elu), (128, Elu), (128, Identity)],
            vec![(256, Elu), (128, Elu), (32, Identity)],
            vec![(256, Silu), (256, Silu), (128, Identity)],
            vec![(256, Elu), (128, Elu), (3, Tanh)],
        ],
    }
}

/// A small model exercising the other options: sinusoidal tau, actor on
/// `[c, z_e, z_hat]`, every activation, map clip and scale.
pub fn small_spec(seed: u64) -> ModelSpec {
    use Activation::*;
    ModelSpec {
        model_id: format!("fixture-small-seed{seed}"),
        trained: false,
        latent_dim: 8,
        context_dim: 4,
        history_len: 3,
        cfm_steps: 3,
        tau: TauSpec::Sinusoidal {
            dim: 4,
            max_period: 100.0,
        },
        actor_input: ActorInput::ContextLocalPredicted,
        map: MapConfig::new(
            MapGeometry {
                rows: 6,
                cols: 4,
                resolution: 0.1,
                center: [0.5, 0.0],
            },
            UnknownPolicy::Fill(-0.2),
            [-0.5, 0.5],
            2.0,
        ),
        action_scale: [1.0, 0.5, 1.5],
        obs_terms: vec![
            ObsTermSpec {
                kind: ObsTermKind::GoalPosition,
                scale: 0.5,
                clip: 2.0,
            },
            ObsTermSpec {
                kind: ObsTermKind::PreviousAction,
                scale: 1.0,
                clip: 1.0,
            },
        ],
        networks: [
            vec![(16, Relu), (8, Identity)],
            vec![(12, Tanh), (4, Identity)],
            vec![(16, Silu), (16, Elu), (8, Identity)],
            vec![(10, Elu), (3, Identity)],
        ],
    }
}

/// A float model: the configuration and f32 weights `[out][in]` row-major
/// plus biases for every layer.
#[derive(Clone, Debug)]
pub struct FloatModel {
    /// Configuration.
    pub spec: ModelSpec,
    /// `(weight, bias)` per layer per network, in [`NetworkId`] order.
    pub layers: [Vec<(Vec<f32>, Vec<f32>)>; 4],
}

impl FloatModel {
    /// Weights drawn from `seed`.
    pub fn seeded(spec: ModelSpec, seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let layers = NetworkId::ALL.map(|id| {
            spec.layer_shapes(id)
                .into_iter()
                .map(|(fan_in, out)| {
                    let bound = 1.0 / (fan_in as f32).sqrt();
                    let w = (0..out * fan_in)
                        .map(|_| rng.uniform(-bound, bound))
                        .collect();
                    let b = (0..out).map(|_| rng.uniform(-bound, bound)).collect();
                    (w, b)
                })
                .collect()
        });
        Self { spec, layers }
    }

    /// The tensors, each weight stored in the dtype `plan(net, layer)`.
    pub fn tensors(&self, plan: impl Fn(NetworkId, usize) -> Dtype) -> Vec<Tensor> {
        let mut out = Vec::new();
        for id in NetworkId::ALL {
            let shapes = self.spec.layer_shapes(id);
            for (i, ((w, b), (fan_in, rows))) in
                self.layers[id as usize].iter().zip(shapes).enumerate()
            {
                out.push(Tensor {
                    name: format!("{}.{i}.weight", id.name()),
                    shape: vec![rows, fan_in],
                    data: encode(w, rows, fan_in, plan(id, i)),
                });
                out.push(Tensor {
                    name: format!("{}.{i}.bias", id.name()),
                    shape: vec![rows],
                    data: TensorData::F32(b.clone()),
                });
            }
        }
        out
    }

    /// The `.dfw` bytes with every weight in one dtype.
    pub fn to_dfw(&self, dtype: Dtype) -> Vec<u8> {
        write_dfw(&self.spec, &self.tensors(|_, _| dtype))
    }
}

/// Per-row symmetric int8: `s = max|w| / 127`, `q = round(w / s)`.
pub fn quantize_rows(w: &[f32], rows: usize, cols: usize) -> (Vec<i8>, Vec<f32>) {
    let mut q = vec![0i8; w.len()];
    let mut scales = vec![0f32; rows];
    for j in 0..rows {
        let row = &w[j * cols..(j + 1) * cols];
        let max = row.iter().fold(0f32, |a, v| a.max(v.abs()));
        let s = if max > 0.0 { max / 127.0 } else { 1.0 };
        scales[j] = s;
        for (k, v) in row.iter().enumerate() {
            q[j * cols + k] = (v / s).round().clamp(-127.0, 127.0) as i8;
        }
    }
    (q, scales)
}

fn encode(w: &[f32], rows: usize, cols: usize, dtype: Dtype) -> TensorData {
    match dtype {
        Dtype::F32 => TensorData::F32(w.to_vec()),
        Dtype::F16 => TensorData::F16(w.iter().map(|&v| f16::from_f32(v)).collect()),
        Dtype::I8 => {
            let (q, scales) = quantize_rows(w, rows, cols);
            TensorData::I8 { q, scales }
        }
    }
}

/// Seeded raw inputs: height maps (m, with unknown cells) and observations.
#[derive(Clone, Debug)]
pub struct InputGen {
    rng: SplitMix64,
}

impl InputGen {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: SplitMix64::new(seed),
        }
    }

    /// A height map: heights in `[-0.3, 0.8)` m, about `unknown` of the
    /// cells NaN.
    pub fn height_map(&mut self, cells: usize, unknown: f32) -> Vec<f32> {
        (0..cells)
            .map(|_| {
                let h = self.rng.uniform(-0.3, 0.8);
                if self.rng.unit_f32() < unknown {
                    f32::NAN
                } else {
                    h
                }
            })
            .collect()
    }

    /// An observation with values in `[-1, 1)`.
    pub fn obs(&mut self, dim: usize) -> Vec<f32> {
        (0..dim).map(|_| self.rng.uniform(-1.0, 1.0)).collect()
    }
}
