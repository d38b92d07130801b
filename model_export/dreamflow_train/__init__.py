"""DreamFlow reference training pipeline.

Part 1 (`dreamflow-train part1`): data collection in the Rust simulator
(`dreamflow_sim`), the height-map VAEs, the CENet-style context encoder, the
CFM latent predictor and the paper's alternatives (MLP, FM, DDPM), Table I,
and the export of the deployed networks to `.dfw` with runtime parity.
See `docs/training.md`.
"""
