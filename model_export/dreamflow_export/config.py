"""Model configuration files (TOML) -> `ModelConfig`, with errors that name
the key. The format is documented in model_export/README.md; an example is
configs/paper.toml."""

from __future__ import annotations

from pathlib import Path

import tomllib

from .dfw import NETWORKS, DfwError, ModelConfig, ObsTerm


class ConfigError(DfwError):
    """A configuration file that is missing a key or holds a bad value."""


def _get(table: dict, key: str, path: str, kind=None, default=None):
    if key not in table:
        if default is not None:
            return default
        raise ConfigError(f"{path}{key}: missing")
    value = table[key]
    if kind is not None and not isinstance(value, kind):
        raise ConfigError(f"{path}{key}: expected {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def _num(table, key, path, default=None) -> float:
    v = _get(table, key, path, (int, float), default)
    return float(v)


def from_dict(d: dict) -> ModelConfig:
    """Builds and validates a configuration from parsed TOML."""
    known = {"model_id", "trained", "dims", "tau", "actor", "map", "observation", "networks"}
    for k in d:
        if k not in known:
            raise ConfigError(f"{k}: unknown key (known: {sorted(known)})")
    dims = _get(d, "dims", "", dict)
    tau = _get(d, "tau", "", dict)
    actor = _get(d, "actor", "", dict)
    mp = _get(d, "map", "", dict)
    for name, table, keys in [
        ("dims", dims, {"latent", "context", "history", "cfm_steps"}),
        ("tau", tau, {"encoding", "dim", "max_period"}),
        ("actor", actor, {"input", "action_scale"}),
        ("map", mp, {"rows", "cols", "resolution", "center", "unknown", "unknown_fill", "clip", "scale"}),
    ]:
        for k in table:
            if k not in keys:
                raise ConfigError(f"{name}.{k}: unknown key (known: {sorted(keys)})")
    obs = _get(d, "observation", "", list)
    nets = _get(d, "networks", "", dict)
    networks = {}
    for net in NETWORKS:
        t = _get(nets, net, "networks.", dict)
        layers = _get(t, "layers", f"networks.{net}.", list)
        parsed = []
        for i, layer in enumerate(layers):
            if not (
                isinstance(layer, list) and len(layer) == 2 and isinstance(layer[0], int) and isinstance(layer[1], str)
            ):
                raise ConfigError(f'networks.{net}.layers[{i}]: expected [out_dim, "activation"]')
            parsed.append((layer[0], layer[1]))
        networks[net] = parsed
    for net in nets:
        if net not in NETWORKS:
            raise ConfigError(f"networks.{net}: unknown network (known: {list(NETWORKS)})")
    terms = []
    for k, t in enumerate(obs):
        if not isinstance(t, dict):
            raise ConfigError(f"observation[{k}]: expected a table")
        terms.append(
            ObsTerm(
                _get(t, "term", f"observation[{k}].", str),
                _num(t, "scale", f"observation[{k}]."),
                _num(t, "clip", f"observation[{k}]."),
            )
        )
    center = _get(mp, "center", "map.", list, [0.0, 0.0])
    clip = _get(mp, "clip", "map.", list)
    scale = _get(actor, "action_scale", "actor.", list)
    if len(center) != 2 or len(clip) != 2 or len(scale) != 3:
        raise ConfigError("map.center, map.clip need 2 values and actor.action_scale 3")
    cfg = ModelConfig(
        model_id=_get(d, "model_id", "", str),
        trained=_get(d, "trained", "", bool, False),
        latent_dim=_get(dims, "latent", "dims.", int),
        context_dim=_get(dims, "context", "dims.", int),
        history_len=_get(dims, "history", "dims.", int),
        cfm_steps=_get(dims, "cfm_steps", "dims.", int),
        tau_encoding=_get(tau, "encoding", "tau.", str),
        tau_dim=_get(tau, "dim", "tau.", int, 1),
        tau_max_period=_num(tau, "max_period", "tau.", 0.0),
        actor_input=_get(actor, "input", "actor.", str),
        action_scale=tuple(float(v) for v in scale),
        map_rows=_get(mp, "rows", "map.", int),
        map_cols=_get(mp, "cols", "map.", int),
        map_resolution=_num(mp, "resolution", "map."),
        map_center=(float(center[0]), float(center[1])),
        unknown_policy=_get(mp, "unknown", "map.", str, "fill"),
        unknown_fill=_num(mp, "unknown_fill", "map."),
        height_clip=(float(clip[0]), float(clip[1])),
        height_scale=_num(mp, "scale", "map.", 1.0),
        obs_terms=terms,
        networks=networks,
    )
    try:
        cfg.validate()
    except ConfigError:
        raise
    except DfwError as e:
        raise ConfigError(str(e)) from None
    return cfg


def load(path: str | Path) -> ModelConfig:
    """Reads and validates a TOML configuration file."""
    try:
        with open(path, "rb") as f:
            d = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML: {e}") from None
    return from_dict(d)
