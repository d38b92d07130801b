"""DreamFlow Runtime exporter: PyTorch checkpoints and policies to `.dfw` weight files.

Modules: `layout` (the format's offsets, codes and the runtime's capacities,
pinned to the Rust source), `spec` (`ModelConfig`), `writer` and `reader`
(the file format; `dfw` re-exports all four), `config` (model configuration
files), `checkpoint` (reading `.pt`/`.safetensors` and mapping keys),
`sources` (ONNX graphs, TorchScript modules, module objects and rsl_rl
checkpoints as the actor), `quantize` (f16 and per-row int8), `numpy_ref`
(the pipeline in numpy, for reports), `convert` (the conversion with its
report), `verify` (the runtime check through `dreamflow stages`), `models`
(reference PyTorch modules, needs torch), `golden` (golden vectors, needs
torch), `cli`.
"""

__version__ = "0.1.0"
