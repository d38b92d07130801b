//! An f64 oracle for the pipeline's wiring: the same stages as
//! `dreamflow_core::Policy`, written the plain way (full concatenated CFM
//! input, no column split, f64 arithmetic, `std` math), reading the weights
//! the policy bound (int8 dequantized). Comparing the two checks the stage
//! plumbing independently of the kernels.

use dreamflow_core::network::Network;
use dreamflow_core::{Activation, ActorInput, NetworkId, Policy, TauEncoding};

/// Outputs of every stage.
#[derive(Clone, Debug)]
pub struct StageOutputs {
    /// Local latent.
    pub z_e: Vec<f64>,
    /// Context.
    pub c: Vec<f64>,
    /// Predicted latent.
    pub z_hat: Vec<f64>,
    /// Action (scaled).
    pub action: Vec<f64>,
}

fn act(a: Activation, x: f64) -> f64 {
    match a {
        Activation::Identity => x,
        Activation::Relu => x.max(0.0),
        Activation::Elu => {
            if x > 0.0 {
                x
            } else {
                x.exp_m1()
            }
        }
        Activation::Tanh => x.tanh(),
        Activation::Silu => x / (1.0 + (-x).exp()),
    }
}

/// Runs a bound network in f64.
pub fn forward(net: &Network<'_>, x: &[f64]) -> Vec<f64> {
    let mut cur = x.to_vec();
    for l in &net.layers {
        let (rows, cols) = l.weights.shape();
        cur = (0..rows)
            .map(|j| {
                let s: f64 = (0..cols).map(|i| l.weights.get(j, i) as f64 * cur[i]).sum();
                act(l.activation, s + l.bias[j] as f64)
            })
            .collect();
    }
    cur
}

fn tau_code(enc: TauEncoding, dim: usize, tau: f64) -> Vec<f64> {
    match enc {
        TauEncoding::Scalar => vec![tau],
        TauEncoding::Sinusoidal { max_period } => {
            let half = dim / 2;
            let w: Vec<f64> = (0..half)
                .map(|i| (max_period as f64).powf(-(i as f64) / half as f64))
                .collect();
            w.iter()
                .map(|w| (tau * w).sin())
                .chain(w.iter().map(|w| (tau * w).cos()))
                .collect()
        }
    }
}

/// All stages from a conditioned map and a conditioned, flattened history.
pub fn run(policy: &Policy<'_>, map: &[f64], history: &[f64]) -> StageOutputs {
    let cfg = policy.config();
    let z_e = forward(policy.network(NetworkId::LocalEncoder), map);
    let c = forward(policy.network(NetworkId::ContextEncoder), history);
    let z_hat = predict(policy, &c, &z_e);
    let mut input = c.clone();
    if cfg.actor_input == ActorInput::ContextLocalPredicted {
        input.extend_from_slice(&z_e);
    }
    input.extend_from_slice(&z_hat);
    let action = forward(policy.network(NetworkId::Actor), &input)
        .iter()
        .zip(cfg.action_scale)
        .map(|(a, s)| a * s as f64)
        .collect();
    StageOutputs {
        z_e,
        c,
        z_hat,
        action,
    }
}

/// K Euler steps `z <- z + (1/K) v(k/K, c, z)` from `z_e`.
pub fn predict(policy: &Policy<'_>, c: &[f64], z_e: &[f64]) -> Vec<f64> {
    let cfg = policy.config();
    let k_steps = cfg.cfm_steps;
    let mut z = z_e.to_vec();
    for k in 0..k_steps {
        let tau = (k as f32 / k_steps as f32) as f64;
        let mut input = tau_code(cfg.tau_encoding, cfg.tau_dim, tau);
        input.extend_from_slice(c);
        input.extend_from_slice(&z);
        let v = forward(policy.network(NetworkId::Cfm), &input);
        for (zi, vi) in z.iter_mut().zip(v) {
            *zi += vi / k_steps as f64;
        }
    }
    z
}
