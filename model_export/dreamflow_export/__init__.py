"""DreamFlow Runtime exporter: PyTorch checkpoints to `.dfw` weight files.

Modules: `dfw` (the file format), `config` (model configuration files),
`checkpoint` (reading `.pt`/`.safetensors` and mapping keys), `quantize`
(f16 and per-row int8), `numpy_ref` (the pipeline in numpy, for reports),
`convert` (the conversion with its report), `models` (reference PyTorch
modules, needs torch), `golden` (golden vectors, needs torch), `cli`.
"""

__version__ = "0.1.0"
