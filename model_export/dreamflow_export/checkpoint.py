"""Reading checkpoints and mapping their keys to weight-file tensor names.

A checkpoint is a PyTorch state dict (`.pt`/`.pth`, plain or rsl_rl-style
with a `model_state_dict` entry; read with `torch.load(weights_only=True)`)
or a `.safetensors` file. A key map (TOML) says where each network's Linear
layers are: a list of prefixes per network; under each prefix the layers are
`{prefix}.{index}.weight/bias` taken in numeric index order (the shape of
`nn.Sequential`), or `{prefix}.weight/bias` for a single layer. Keys matched
by an `ignore` glob are dropped; any other key left over is an error.
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from .dfw import NETWORKS, DfwError


class CheckpointError(DfwError):
    """A checkpoint that does not match the configuration or the key map."""


@dataclass
class KeyMap:
    """Where each network's layers live in a checkpoint."""

    networks: dict[str, list[str]]
    ignore: list[str] = field(default_factory=list)


#: The key map of `models.DreamFlowModel` state dicts.
DEFAULT_KEY_MAP = KeyMap(
    networks={
        "local_encoder": ["local_encoder.trunk.net", "local_encoder.mu.net"],
        "context_encoder": ["context_encoder.net"],
        "cfm": ["cfm.net"],
        "actor": ["actor.net"],
    },
    ignore=["local_encoder.logvar.*", "action_scale"],
)


def load_key_map(path: str | Path) -> KeyMap:
    with open(path, "rb") as f:
        d = tomllib.load(f)
    nets = d.get("networks")
    if not isinstance(nets, dict):
        raise CheckpointError(f"{path}: missing [networks] table")
    out = {}
    for net in NETWORKS:
        v = nets.get(net)
        if isinstance(v, str):
            v = [v]
        if not (isinstance(v, list) and v and all(isinstance(p, str) for p in v)):
            raise CheckpointError(f"{path}: networks.{net}: expected a prefix or a list of prefixes")
        out[net] = v
    for k in nets:
        if k not in NETWORKS:
            raise CheckpointError(f"{path}: networks.{k}: unknown network")
    ignore = d.get("ignore", [])
    if not (isinstance(ignore, list) and all(isinstance(p, str) for p in ignore)):
        raise CheckpointError(f"{path}: ignore: expected a list of glob patterns")
    return KeyMap(out, ignore)


def torch_load(path: str | Path):
    """`torch.load(path, weights_only=True)`, its failures as one-line
    `CheckpointError`s: a pickle that `weights_only` refuses (a custom
    class, arbitrary code) and a damaged or non-PyTorch file."""
    import pickle

    import torch

    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        m = re.search(r"WeightsUnpickler error: ([^\n]*)", str(e))
        why = _short(m.group(1) if m else str(e))
        raise CheckpointError(
            f"{path}: refused by torch.load(weights_only=True), which reads only tensors and plain containers: {why}"
        ) from None
    except OSError:
        raise
    except Exception as e:  # damaged zip, truncated pickle, not a checkpoint at all
        why = f"{type(e).__name__}: {_short(str(e))}"
        raise CheckpointError(f"{path}: not a readable PyTorch checkpoint ({why})") from None


def _short(text: str) -> str:
    """The first line of `text`, first sentence, without terminal escapes, at most 160 characters."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", text).strip()
    line = text.splitlines()[0] if text else "no detail"
    line = line.split(". ")[0]
    return line if len(line) <= 160 else line[:157] + "..."


def load_state_dict(path: str | Path) -> dict[str, np.ndarray]:
    """Reads a checkpoint into float32 numpy arrays (float tensors only)."""
    path = Path(path)
    if path.suffix == ".safetensors":
        from safetensors.numpy import load_file

        try:
            raw = load_file(str(path))
        except OSError:
            raise
        except Exception as e:
            raise CheckpointError(f"{path}: not a readable safetensors file ({type(e).__name__}: {e})") from None
        out = {}
        for k, v in raw.items():
            if v.dtype.kind != "f":
                raise CheckpointError(f"{k}: dtype {v.dtype} is not a float type")
            out[k] = v.astype(np.float32)
        return out
    try:
        import torch
    except ImportError:
        raise CheckpointError(f"{path}: reading .pt checkpoints needs torch (pip install .[torch])") from None
    obj = torch_load(path)
    if isinstance(obj, dict) and "model_state_dict" in obj:
        obj = obj["model_state_dict"]
    elif isinstance(obj, dict) and "actor_state_dict" in obj:
        obj = rsl_rl_actor(obj)
    if not isinstance(obj, dict):
        raise CheckpointError(f"{path}: not a state dict")
    out = {}
    for k, v in obj.items():
        if not hasattr(v, "dtype"):
            raise CheckpointError(f"{k}: not a tensor")
        if not v.dtype.is_floating_point:
            raise CheckpointError(f"{k}: dtype {v.dtype} is not a float type")
        out[k] = v.detach().to(torch.float32).cpu().numpy()
    return out


#: rsl_rl's `EmpiricalNormalization` computes `(x - mean) / (std + eps)` with this default eps.
RSL_RL_NORMALIZER_EPS = 1e-2


def rsl_rl_actor(ckpt: dict) -> dict:
    """The deployable part of an rsl_rl (>= 5) checkpoint as written by
    `OnPolicyRunner.save`: `actor_state_dict` under the prefix `actor.`
    (its MLP is `actor.mlp.{0,2,4..}`). The critic, the optimizer state and
    the iteration are not deployed and are dropped. The action
    distribution's `std_param`/`log_std_param` stay (key maps ignore them:
    deployment uses the mean). An empirical observation normalizer
    (`obs_normalizer._mean`, `_std`) is folded into the first layer,
    exactly: `W' = W / (std + eps)`, `b' = b - W' mean`."""
    actor = dict(ckpt["actor_state_dict"])
    if "obs_normalizer._mean" in actor:
        mean = actor.pop("obs_normalizer._mean").reshape(-1).double()
        std = actor.pop("obs_normalizer._std").reshape(-1).double()
        actor.pop("obs_normalizer._var", None)
        actor.pop("obs_normalizer.count", None)
        w, b = actor.get("mlp.0.weight"), actor.get("mlp.0.bias")
        if w is None or b is None:
            raise CheckpointError("rsl_rl actor: normalizer present but no first layer `mlp.0`")
        if w.shape[1] != mean.shape[0]:
            raise CheckpointError(
                f"rsl_rl actor: normalizer width {mean.shape[0]} does not match `mlp.0.weight` {tuple(w.shape)}"
            )
        w2 = w.double() / (std + RSL_RL_NORMALIZER_EPS)[None, :]
        actor["mlp.0.weight"] = w2.float()
        actor["mlp.0.bias"] = (b.double() - w2 @ mean).float()
    return {f"actor.{k}": v for k, v in actor.items()}


def merge(base: dict[str, np.ndarray], state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """`state` over `base` (for example an rsl_rl policy over the part-1
    encoders); a key in both is refused."""
    both = sorted(set(base) & set(state))
    if both:
        raise CheckpointError(f"--base: tensor `{both[0]}` is in both the checkpoint and the base")
    return {**base, **state}


def map_keys(state: dict[str, np.ndarray], key_map: KeyMap) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    """Renames checkpoint tensors to `{net}.{i}.weight/bias`; also returns
    the checkpoint key of each renamed tensor (for messages). Networks the
    key map does not list are skipped."""
    used: set[str] = set()
    out: dict[str, np.ndarray] = {}
    origin: dict[str, str] = {}
    for net in NETWORKS:
        if net not in key_map.networks:  # provided elsewhere (a policy source's actor)
            continue
        i = 0
        for prefix in key_map.networks[net]:
            if f"{prefix}.weight" in state:
                layers = [(f"{prefix}.weight", f"{prefix}.bias")]
            else:
                pat = re.compile(re.escape(prefix) + r"\.(\d+)\.weight$")
                idx = sorted(int(m.group(1)) for k in state if (m := pat.match(k)))
                layers = [(f"{prefix}.{n}.weight", f"{prefix}.{n}.bias") for n in idx]
            if not layers:
                raise CheckpointError(f"key map: no layers found under prefix `{prefix}` for {net}")
            for wkey, bkey in layers:
                if bkey not in state:
                    raise CheckpointError(f"missing tensor `{bkey}` (bias of `{wkey}`)")
                out[f"{net}.{i}.weight"] = state[wkey]
                out[f"{net}.{i}.bias"] = state[bkey]
                origin[f"{net}.{i}.weight"], origin[f"{net}.{i}.bias"] = wkey, bkey
                used.update((wkey, bkey))
                i += 1
    for k in state:
        if k not in used and not any(fnmatch.fnmatchcase(k, g) for g in key_map.ignore):
            raise CheckpointError(f"unexpected tensor `{k}` (not mapped by the key map and not ignored)")
    return out, origin


def without_actor(key_map: KeyMap) -> KeyMap:
    """`key_map` for a base under a policy source: the actor comes from the
    source, so the base's actor tensors (under the actor prefixes, or
    `actor.*`) are ignored."""
    nets = {k: v for k, v in key_map.networks.items() if k != "actor"}
    ignore = [*key_map.ignore, "actor.*", *(f"{p}.*" for p in key_map.networks.get("actor", []))]
    return KeyMap(nets, ignore)
