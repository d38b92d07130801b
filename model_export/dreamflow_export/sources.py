"""Policies as users have them, read into the actor network of a `.dfw`.

- **ONNX** (`policy.onnx`, Isaac Lab / legged_gym export): the layer
  structure and the activations are read from the graph: `Gemm`, `MatMul`
  (+ `Add`), `Relu`, `Elu` (alpha 1), `Tanh`, SiLU (`Sigmoid` + `Mul`, or a
  `Silu`/`Swish` op), and an observation normalizer before the first layer
  (`Sub`/`Add` by a constant, then `Div`/`Mul` by a constant), folded into
  the first layer: `W' = W diag(a)`, `b' = b + W c` for `x' = a x + c`
  (exact in real arithmetic; computed in float64, stored as float32).
  A constant `Mul`/`Div` right after a layer is folded into that layer.
  `Identity` and `Dropout` pass through. Any other node is refused with
  its name (`SourceError`). Executed with onnxruntime for the check.
- **TorchScript** (`exported/policy.pt`; detected by content:
  `torch.jit.load` succeeds): the scripted module is exported to an ONNX
  graph in memory (`torch.onnx.export`, TorchScript exporter) and read as
  above; the check executes the TorchScript module itself. Needs torch
  below 2.16, which removed TorchScript; with a newer torch a TorchScript
  archive (a zip holding `constants.pkl` or `code/`) is refused with a
  `SourceError` that says so, and other `.pt` files read as before.
- **A module object** (Python API, `from_module`): likewise, executed as
  the module itself.
- **rsl_rl checkpoints**: `model_state_dict` of an `ActorCritic`
  (`actor.N.*`, `critic.N.*`, `std` or `log_std`, optional
  `actor_obs_normalizer`/`critic_obs_normalizer` or a top-level
  `obs_norm_state_dict`), and rsl_rl >= 5 `actor_state_dict`. The actor's
  Linear layers are taken in index order, its normalizer is folded exactly
  (`W' = W / (std + eps)`, `b' = b - W' mean`, eps = 1e-2); the critic,
  std/log_std and optimizer state are not deployed. A state dict holds no
  activations: they come from the configuration, and the report says so.
"""

from __future__ import annotations

import io
import re
import warnings
import zipfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .checkpoint import RSL_RL_NORMALIZER_EPS, rsl_rl_actor
from .spec import DfwError, ModelConfig


class SourceError(DfwError):
    """A policy graph or checkpoint the runtime cannot run; names the node."""


@dataclass
class SourceLayer:
    """One dense layer read from a source: float64 `[out, in]` weight, bias,
    the activation after it (None when the source has no activations) and
    the node or key it came from (for messages)."""

    weight: np.ndarray
    bias: np.ndarray
    activation: str | None
    node: str


@dataclass
class ActorSource:
    """The actor network as read from a policy source."""

    kind: str  # "onnx" | "torchscript" | "module" | "rsl_rl" | "rsl_rl5"
    path: str
    layers: list[SourceLayer]
    #: Runs the source on observations `[N, in]` (float32) -> raw actions `[N, 3]`; None if not executable.
    forward: Callable[[np.ndarray], np.ndarray] | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def activations_from(self) -> str:
        return "graph" if all(layer.activation is not None for layer in self.layers) else "configuration"

    def weights(self) -> dict[str, np.ndarray]:
        """`actor.{i}.weight/bias` as float32."""
        out = {}
        for i, layer in enumerate(self.layers):
            out[f"actor.{i}.weight"] = layer.weight.astype(np.float32)
            out[f"actor.{i}.bias"] = layer.bias.astype(np.float32)
        return out

    def origin(self) -> dict[str, str]:
        out = {}
        for i, layer in enumerate(self.layers):
            out[f"actor.{i}.weight"] = f"{layer.node} (weight)"
            out[f"actor.{i}.bias"] = f"{layer.node} (bias)"
        return out

    def check_config(self, cfg: ModelConfig) -> None:
        """Refuses a configuration whose actor layers differ from the source's
        (count, widths and, for graph sources, activations); names the layer."""
        conf = cfg.networks["actor"]
        if len(conf) != len(self.layers):
            raise SourceError(
                f"networks.actor.layers: the configuration has {len(conf)} layers, the {self.kind} model "
                f"{self.path} has {len(self.layers)} ({', '.join(lay.node for lay in self.layers)})"
            )
        fan_in = cfg.network_input("actor")
        for i, ((out, act), layer) in enumerate(zip(conf, self.layers, strict=True)):
            shape = (out, fan_in)
            if tuple(layer.weight.shape) != shape:
                raise SourceError(
                    f"networks.actor.layers[{i}]: the configuration implies a weight {shape}, the model's layer "
                    f"`{layer.node}` has {tuple(layer.weight.shape)}"
                )
            if layer.activation is not None and layer.activation != act:
                raise SourceError(
                    f"networks.actor.layers[{i}]: the configuration says {act!r}, the model computes "
                    f"{layer.activation!r} after layer `{layer.node}`"
                )
            fan_in = out

    def describe(self) -> str:
        return f"{self.kind} {self.path}"


# --------------------------------------------------------------------------- ONNX graphs

_ACT_OPS = {"Relu": "relu", "Elu": "elu", "Tanh": "tanh", "Silu": "silu", "Swish": "silu"}
_PASS_OPS = {"Identity", "Dropout"}
_FOLD_OPS = {
    "Add": np.add,
    "Sub": np.subtract,
    "Mul": np.multiply,
    "Div": np.divide,
}


def _attrs(node) -> dict:
    from onnx import helper

    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _vector(value: np.ndarray, width: int, node, what: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64)
    if v.size == 1:
        return np.full(width, float(v.reshape(-1)[0]))
    if v.size != width or (v.ndim > 1 and max(v.shape) != v.size):
        raise SourceError(
            f"node `{node.name}` ({node.op_type}): {what} of shape {v.shape} does not broadcast to {width}"
        )
    return v.reshape(-1)


def graph_layers(model, label: str = "graph") -> tuple[list[SourceLayer], list[str]]:
    """Dense layers and activations of a single-input, single-output ONNX
    policy graph (`onnx.ModelProto`); refuses anything else naming the node."""
    from onnx import numpy_helper

    g = model.graph
    consts: dict[str, np.ndarray] = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    inputs = [i for i in g.input if i.name not in consts]
    if len(inputs) != 1:
        raise SourceError(f"{label}: a policy graph has one input, this one {[i.name for i in inputs]}")
    if len(g.output) != 1:
        raise SourceError(f"{label}: a policy graph has one output, this one {[o.name for o in g.output]}")
    cur = inputs[0].name
    layers: list[SourceLayer] = []
    notes: list[str] = []
    open_layer = False  # the last layer has no activation yet (a bias add or scale may follow)
    pre_a: np.ndarray | float = 1.0  # normalizer before the first layer: x' = pre_a * x + pre_c
    pre_c: np.ndarray | float = 0.0
    pre_nodes: list[str] = []
    sigmoid: tuple[str, str] | None = None  # (output, node name) of a Sigmoid(cur) awaiting its Mul

    def nm(node) -> str:
        return node.name or f"{node.op_type}({', '.join(node.output)})"

    def refuse(node, why: str) -> SourceError:
        return SourceError(f"{label}: node `{nm(node)}` ({node.op_type}): {why}")

    for node in g.node:
        op = node.op_type
        ins = [i for i in node.input if i]
        if op == "Constant":
            a = _attrs(node)
            if "value" not in a:
                raise refuse(node, "only tensor constants are supported")
            consts[node.output[0]] = numpy_helper.to_array(a["value"])
            continue
        if ins and all(i in consts for i in ins):
            if op in _FOLD_OPS and len(ins) == 2:
                consts[node.output[0]] = _FOLD_OPS[op](consts[ins[0]].astype(np.float64), consts[ins[1]])
            elif op in ("Sqrt", "Neg", "Reciprocal", "Identity"):
                f = {"Sqrt": np.sqrt, "Neg": np.negative, "Reciprocal": np.reciprocal, "Identity": np.asarray}[op]
                consts[node.output[0]] = f(consts[ins[0]].astype(np.float64))
            elif op == "Transpose":
                consts[node.output[0]] = np.transpose(consts[ins[0]], _attrs(node).get("perm"))
            else:
                raise refuse(node, "constant expression the exporter cannot evaluate")
            continue
        dyn = [i for i in ins if i not in consts]
        if sigmoid is not None and op == "Mul" and sorted(dyn) == sorted([cur, sigmoid[0]]):
            if not layers or not open_layer:
                raise refuse(node, "SiLU (x * sigmoid(x)) not directly after a dense layer")
            layers[-1].activation = "silu"
            open_layer, sigmoid, cur = False, None, node.output[0]
            continue
        if dyn != [cur]:
            raise refuse(node, f"reads {dyn}; the runtime runs a chain of dense layers on one input `{cur}`")
        if sigmoid is not None:
            raise refuse(node, f"a Sigmoid (`{sigmoid[1]}`) not followed by x * sigmoid(x): the runtime has no sigmoid")
        out = node.output[0]
        const = [consts[i] for i in ins if i in consts]
        if op in ("Gemm", "MatMul"):
            a = _attrs(node)
            if op == "Gemm":
                if a.get("transA", 0) or node.input[0] != cur:
                    raise refuse(node, "transposed or constant first operand")
                w = np.asarray(consts[node.input[1]], dtype=np.float64)
                w = w * a.get("alpha", 1.0)
                w = w if a.get("transB", 0) else w.T
                b = np.zeros(w.shape[0])
                if len(node.input) > 2 and node.input[2]:
                    b = _vector(consts[node.input[2]] * a.get("beta", 1.0), w.shape[0], node, "bias")
            else:
                if node.input[0] != cur or node.input[1] not in consts:
                    raise refuse(node, "only x @ W with a constant W is supported")
                w = np.asarray(consts[node.input[1]], dtype=np.float64)
                if w.ndim != 2:
                    raise refuse(node, f"weight of rank {w.ndim}")
                w, b = w.T, np.zeros(w.shape[1])
            if layers and open_layer:
                raise refuse(node, "two dense layers without an activation between them (write the product)")
            if not layers:
                width = w.shape[1]
                pa, pc = _vector(pre_a, width, node, "normalizer scale"), _vector(pre_c, width, node, "normalizer")
                if pre_nodes:
                    b = b + w @ pc
                    w = w * pa[None, :]
                    notes.append(f"normalizer ({', '.join(pre_nodes)}) folded into the first layer `{nm(node)}`")
            layers.append(SourceLayer(w, b, None, nm(node)))
            open_layer = True
        elif op in ("Add", "Sub") and len(const) == 1:
            c = np.asarray(const[0], dtype=np.float64)
            if op == "Sub":
                if node.input[0] != cur:
                    raise refuse(node, "constant minus x is not supported")
                c = -c
            if not layers:
                pre_c = pre_c + c
                pre_nodes.append(nm(node))
            elif open_layer:
                layers[-1].bias = layers[-1].bias + _vector(c, layers[-1].bias.size, node, "bias")
            else:
                raise refuse(node, "an offset after an activation cannot be run by the runtime")
        elif op in ("Mul", "Div") and len(const) == 1:
            c = np.asarray(const[0], dtype=np.float64)
            if op == "Div":
                if node.input[0] != cur:
                    raise refuse(node, "constant divided by x is not supported")
                c = 1.0 / c
            if not layers:
                pre_a, pre_c = pre_a * c, pre_c * c
                pre_nodes.append(nm(node))
            elif open_layer:
                s = _vector(c, layers[-1].bias.size, node, "scale")
                layers[-1].weight = layers[-1].weight * s[:, None]
                layers[-1].bias = layers[-1].bias * s
                notes.append(f"scale `{nm(node)}` folded into layer `{layers[-1].node}`")
            else:
                raise refuse(node, "a scale after an activation cannot be run by the runtime")
        elif op == "Sigmoid":
            sigmoid = (out, nm(node))
            continue  # cur stays: the Mul reads cur and the sigmoid
        elif op in _ACT_OPS:
            if not layers or not open_layer:
                raise refuse(node, "activation not directly after a dense layer")
            if op == "Elu" and abs(_attrs(node).get("alpha", 1.0) - 1.0) > 0:
                raise refuse(node, f"ELU alpha {_attrs(node)['alpha']} (the runtime's ELU has alpha 1)")
            layers[-1].activation = _ACT_OPS[op]
            open_layer = False
        elif op in _PASS_OPS:
            pass
        else:
            raise refuse(node, "operation the runtime cannot run")
        cur = out
    if sigmoid is not None:
        raise SourceError(f"{label}: node `{sigmoid[1]}` (Sigmoid): the runtime has no sigmoid")
    if cur != g.output[0].name:
        raise SourceError(f"{label}: the output `{g.output[0].name}` is not the end of the dense chain `{cur}`")
    if not layers:
        raise SourceError(f"{label}: no dense layer found")
    for layer in layers:
        if layer.activation is None:
            layer.activation = "identity"
    return layers, notes


def from_onnx(path: str | Path) -> ActorSource:
    try:
        import onnx
    except ImportError:
        raise SourceError(f"{path}: reading ONNX needs the onnx package (pip install .[onnx])") from None
    try:
        model = onnx.load(str(path))
    except Exception as e:  # noqa: BLE001 (the protobuf parser raises several types)
        raise SourceError(f"{path}: not a readable ONNX model: {e}") from None
    layers, notes = graph_layers(model, str(path))
    src = ActorSource("onnx", str(path), layers, None, notes)
    try:
        import onnxruntime as ort
    except ImportError:
        src.notes.append("onnxruntime not installed: the ONNX graph is not executed")
        return src
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    # Isaac Lab exports without dynamic axes: a fixed batch of 1 is run row by row.
    fixed_batch = bool(inp.shape) and isinstance(inp.shape[0], int)

    def forward(x: np.ndarray) -> np.ndarray:
        x = np.ascontiguousarray(x, dtype=np.float32)
        if fixed_batch:
            n = inp.shape[0]
            rows = [sess.run(None, {inp.name: x[i : i + n]})[0] for i in range(0, len(x), n)]
            return np.concatenate(rows)
        return np.asarray(sess.run(None, {inp.name: x})[0])

    src.forward = forward
    return src


def _torch_to_onnx(module, width: int, label: str):
    import onnx
    import torch

    buf = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            torch.onnx.export(
                module,
                (torch.zeros(1, width),),
                buf,
                dynamo=False,
                input_names=["obs"],
                output_names=["actions"],
                dynamic_axes={"obs": {0: "n"}, "actions": {0: "n"}},
            )
        except Exception as e:  # noqa: BLE001 (the exporter raises many types)
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise SourceError(f"{label}: cannot trace the module's graph on a [1, {width}] input: {first}") from None
    return onnx.load_from_string(buf.getvalue())


def _torch_forward(module):
    import torch

    def forward(x: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            out = module(torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32)))
        if isinstance(out, (tuple, list)):
            out = out[0]
        return out.detach().cpu().numpy()

    return forward


def from_module(module, width: int, label: str = "module", kind: str = "module") -> ActorSource:
    """A policy `torch.nn.Module` (or ScriptModule) taking `[N, width]`
    observations: its graph is read through an ONNX export, and it is
    executed as itself for the check."""
    module = module.eval()
    layers, notes = graph_layers(_torch_to_onnx(module, width, label), label)
    return ActorSource(kind, label, layers, _torch_forward(module), notes)


def is_torchscript_archive(path: str | Path) -> bool:
    """Whether the zip in `path` is a TorchScript archive (`torch.jit.save`
    writes `constants.pkl` and a `code/` folder; either one marks it, and
    `torch.save`'s zips of pickled objects hold neither)."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, UnicodeError):
        return False
    return any(n.endswith("/constants.pkl") or "/code/" in n for n in names)


def load_torchscript(path: str | Path):
    """The TorchScript module in `path`, or None when it is not one (a
    pickled state dict: `torch.jit.load` refuses it). On a torch without
    TorchScript (2.16 removed `torch.jit.load`) a TorchScript archive is a
    `SourceError` that says so, and any other zip is None (read as a state
    dict, as before)."""
    try:
        import torch
    except ImportError:
        return None
    load = getattr(getattr(torch, "jit", None), "load", None)
    if load is None:
        if is_torchscript_archive(path):
            raise SourceError(
                f"{path}: a TorchScript archive, which torch {torch.__version__} cannot read "
                "(torch 2.16 removed TorchScript): install torch < 2.16 "
                "(`pip install 'torch<2.16'`), or export the policy to ONNX"
            )
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.jit deprecation notices
            return load(str(path), map_location="cpu")
    except (RuntimeError, ValueError):
        return None


# --------------------------------------------------------------------------- rsl_rl state dicts

_RSL_RL_KEYS = re.compile(r"^(actor\.|critic\.|std$|log_std$|actor_obs_normalizer\.|critic_obs_normalizer\.)")


def is_rsl_rl_actor_critic(state: dict) -> bool:
    """An rsl_rl `ActorCritic` state dict (`actor.N`, `critic.N`, `std`/`log_std`, normalizers)."""
    return (
        "actor.0.weight" in state
        and any(k.startswith("critic.") for k in state)
        and all(_RSL_RL_KEYS.match(k) for k in state)
    )


def _fold_normalizer(w, b, mean, std, eps=RSL_RL_NORMALIZER_EPS):
    mean = np.asarray(mean, np.float64).reshape(-1)
    std = np.asarray(std, np.float64).reshape(-1)
    if w.shape[1] != mean.size or std.size != mean.size:
        raise SourceError(f"normalizer width {mean.size} does not match the first layer {tuple(w.shape)}")
    w2 = w / (std + eps)[None, :]
    return w2, b - w2 @ mean


def _linear_chain(state: dict, prefix: str, label: str) -> list[SourceLayer]:
    pat = re.compile(re.escape(prefix) + r"(\d+)\.weight$")
    idx = sorted(int(m.group(1)) for k in state if (m := pat.match(k)))
    if not idx:
        raise SourceError(f"{label}: no layers `{prefix}N.weight`")
    layers = []
    for n in idx:
        wk, bk = f"{prefix}{n}.weight", f"{prefix}{n}.bias"
        if bk not in state:
            raise SourceError(f"{label}: missing `{bk}`")
        layers.append(
            SourceLayer(np.asarray(state[wk], np.float64), np.asarray(state[bk], np.float64), None, f"{prefix}{n}")
        )
    return layers


def from_rsl_rl(obj: dict, label: str) -> ActorSource:
    """The actor of an rsl_rl checkpoint (`model_state_dict` of an
    ActorCritic, optional `obs_norm_state_dict`), normalizer folded."""
    state = {k: np.asarray(v.detach().cpu().double().numpy()) for k, v in obj["model_state_dict"].items()}
    layers = _linear_chain(state, "actor.", label)
    notes = []
    norm = None

    def std_of(d: dict, prefix: str) -> np.ndarray:
        if f"{prefix}_std" in d:
            return np.asarray(d[f"{prefix}_std"], np.float64)
        if f"{prefix}_var" in d:
            return np.sqrt(np.asarray(d[f"{prefix}_var"], np.float64))
        raise SourceError(f"{label}: normalizer `{prefix}_mean` without `_std` or `_var`")

    if "actor_obs_normalizer._mean" in state:
        p = "actor_obs_normalizer."
        norm = (state[p + "_mean"], std_of(state, p), "actor_obs_normalizer")
    elif isinstance(obj.get("obs_norm_state_dict"), dict):
        n = {k: v.detach().cpu().double().numpy() for k, v in obj["obs_norm_state_dict"].items()}
        norm = (n["_mean"], std_of(n, ""), "obs_norm_state_dict")
    if norm is not None:
        layers[0].weight, layers[0].bias = _fold_normalizer(layers[0].weight, layers[0].bias, norm[0], norm[1])
        notes.append(f"{norm[2]} ((x - mean) / (std + {RSL_RL_NORMALIZER_EPS})) folded into `actor.0`")
    dropped = sorted({k.split(".")[0] for k in state if not k.startswith(("actor.", "actor_obs_normalizer."))})
    if dropped:
        notes.append(f"not deployed: {', '.join(dropped)} (critic, action std: deployment uses the mean)")
    return ActorSource("rsl_rl", label, layers, None, notes)


def from_rsl_rl5(obj: dict, label: str) -> ActorSource:
    """The actor of an rsl_rl >= 5 checkpoint (`actor_state_dict`, MLP `mlp.N`)."""
    actor = rsl_rl_actor(obj)
    state = {k: v.detach().cpu().double().numpy() for k, v in actor.items()}
    layers = _linear_chain(state, "actor.mlp.", label)
    notes = []
    if "obs_normalizer._mean" in obj["actor_state_dict"]:
        notes.append(f"obs_normalizer ((x - mean) / (std + {RSL_RL_NORMALIZER_EPS})) folded into `actor.mlp.0`")
    notes.append("not deployed: critic, optimizer state, action distribution std")
    return ActorSource("rsl_rl5", label, layers, None, notes)


def detect(path: str | Path, cfg: ModelConfig) -> ActorSource | None:
    """The actor source in `path` (ONNX, TorchScript, rsl_rl checkpoint), or
    None for a plain state dict (read with a key map)."""
    path = Path(path)
    if path.suffix == ".onnx":
        return from_onnx(path)
    if path.suffix == ".safetensors":
        return None
    with open(path, "rb") as f:
        head = f.read(4)
    if head[:2] == b"PK":  # zip: torch.save or torch.jit.save
        ts = load_torchscript(path)
        if ts is not None:
            return from_module(ts, cfg.network_input("actor"), str(path), "torchscript")
    elif path.suffix not in (".pt", ".pth"):
        return from_onnx(path)
    from .checkpoint import torch_load

    obj = torch_load(path)
    if isinstance(obj, dict) and "actor_state_dict" in obj:
        return from_rsl_rl5(obj, str(path))
    if isinstance(obj, dict) and isinstance(obj.get("model_state_dict"), dict):
        if is_rsl_rl_actor_critic(obj["model_state_dict"]):
            return from_rsl_rl(obj, str(path))
    return None
