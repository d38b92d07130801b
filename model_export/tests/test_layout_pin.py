"""The Python format contract (`dreamflow_export.layout`) pinned to the Rust
source: every constant of `runtime/core/src/weight_file/layout.rs` (top
level and the `header`, `config`, `entry` modules), every capacity of
`runtime/core/src/capacity.rs`, and the codes and names of the enums
(`Dtype`, `Activation`, `ObsTermKind` with its sizes, `NetworkId`,
`ActorInput`) are parsed from the Rust files and compared with Python. A
modified copy of the Rust files proves the comparison fails on any drift."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from dreamflow_export import layout

CORE = Path(__file__).resolve().parents[2] / "runtime" / "core" / "src"
LAYOUT_RS = Path("weight_file") / "layout.rs"
CAPACITY_RS = Path("capacity.rs")

_CONST = re.compile(r"pub const (\w+): [\w\[\]; ]+ = ([^;]+);")


def _value(text: str):
    text = text.strip()
    m = re.fullmatch(r'\*b"([^"]*)"', text)
    if m:
        return m.group(1).encode("ascii")
    return int(text.replace("_", ""), 0)


def rust_constants(core: Path) -> dict[str, object]:
    """`{"MAGIC": b"..", "header::FILE_LEN": 16, "capacity::MAX_WIDTH": 1024, ...}`
    from the two Rust files (constants inside `impl` blocks are skipped)."""
    out: dict[str, object] = {}
    module, depth, impl_depth = None, 0, None
    for line in (core / LAYOUT_RS).read_text().splitlines():
        code = line.split("//", 1)[0]
        m = re.match(r"\s*pub mod (\w+) \{", code)
        if m:
            module = m.group(1)
        if re.match(r"\s*impl\b", code):
            impl_depth = depth
        c = _CONST.search(code)
        if c and impl_depth is None:
            out[f"{module}::{c.group(1)}" if module else c.group(1)] = _value(c.group(2))
        depth += code.count("{") - code.count("}")
        if module and depth == 0:
            module = None
        if impl_depth is not None and depth == impl_depth:
            impl_depth = None
    for line in (core / CAPACITY_RS).read_text().splitlines():
        c = _CONST.search(line.split("//", 1)[0])
        if c:
            out[f"capacity::{c.group(1)}"] = _value(c.group(2))
    return out


def rust_enums(core: Path) -> dict[str, dict]:
    """Per enum: `{variant: code}` (declared discriminants or declaration
    order), `name()` strings and `size()` values where the impl has them."""
    text = (core / LAYOUT_RS).read_text()
    enums: dict[str, dict] = {}
    for m in re.finditer(r"pub enum (\w+) \{(.*?)\n\}", text, re.S):
        body = re.sub(r"///.*", "", m.group(2))
        variants = re.findall(r"^\s*(\w+)(?:\s*=\s*(\d+))?\s*[,{]", body, re.M)
        codes = {v: (int(c) if c else i) for i, (v, c) in enumerate(variants)}
        enums[m.group(1)] = {"codes": codes, "names": {}, "sizes": {}}
    for m in re.finditer(r"impl (\w+) \{(.*?)\n\}", text, re.S):
        if m.group(1) not in enums:
            continue
        for fn, key in (("name", "names"), ("size", "sizes")):
            f = re.search(rf"pub fn {fn}\(self\)[^{{]*\{{(.*?)\n    \}}", m.group(2), re.S)
            if not f:
                continue
            for arm in re.finditer(r"((?:Self::\w+\s*\|?\s*)+)=>\s*(\"[^\"]*\"|\d+)", f.group(1)):
                val = arm.group(2)
                val = val.strip('"') if val.startswith('"') else int(val)
                for v in re.findall(r"Self::(\w+)", arm.group(1)):
                    enums[m.group(1)][key][v] = val
    return enums


def python_constants() -> dict[str, object]:
    out: dict[str, object] = {}
    for name in (
        "MAGIC",
        "VERSION_MAJOR",
        "VERSION_MINOR",
        "HEADER_LEN",
        "CONFIG_LEN",
        "TENSOR_ENTRY_LEN",
        "DATA_ALIGN",
        "MAX_TENSORS",
        "MODEL_ID_LEN",
        "FLAG_TRAINED",
    ):
        out[name] = getattr(layout, name)
    for ns in ("header", "config", "entry", "capacity"):
        for k, v in vars(getattr(layout, ns)).items():
            if k.isupper():
                out[f"{ns}::{k}"] = v
    return out


def python_enums() -> dict[str, dict]:
    def by_name(table, names):
        return {v: table[n] for v, n in names.items()}

    return {
        "Dtype": layout.DTYPES,
        "Activation": layout.ACTIVATIONS,
        "ObsTermKind": {k: code for k, (code, _) in layout.OBS_TERMS.items()},
        "ObsTermKind.size": {k: size for k, (_, size) in layout.OBS_TERMS.items()},
        "NetworkId": {n: i for i, n in enumerate(layout.NETWORKS)},
        "ActorInput": by_name(layout.ACTOR_INPUTS, {v: k for k, v in layout.ACTOR_INPUT_VARIANTS.items()}),
    }


def differences(core: Path) -> list[str]:
    """Every disagreement between the Rust files under `core` and `layout`."""
    diffs = []
    rust, py = rust_constants(core), python_constants()
    for k in sorted(set(rust) | set(py)):
        if k not in py:
            diffs.append(f"{k}: in Rust ({rust[k]!r}), missing in dreamflow_export.layout")
        elif k not in rust:
            diffs.append(f"{k}: in dreamflow_export.layout ({py[k]!r}), missing in Rust")
        elif rust[k] != py[k]:
            diffs.append(f"{k}: Rust {rust[k]!r}, Python {py[k]!r}")
    enums, pe = rust_enums(core), python_enums()
    for enum in ("Dtype", "Activation", "ObsTermKind", "NetworkId"):
        e = enums[enum]
        # Rust {variant: code} + {variant: name} -> {name: code}
        got = {e["names"][v]: c for v, c in e["codes"].items()}
        if got != pe[enum]:
            diffs.append(f"enum {enum}: Rust {got}, Python {pe[enum]}")
    sizes = {enums["ObsTermKind"]["names"][v]: s for v, s in enums["ObsTermKind"]["sizes"].items()}
    if sizes != pe["ObsTermKind.size"]:
        diffs.append(f"ObsTermKind sizes: Rust {sizes}, Python {pe['ObsTermKind.size']}")
    if enums["ActorInput"]["codes"] != pe["ActorInput"]:
        diffs.append(f"enum ActorInput: Rust {enums['ActorInput']['codes']}, Python {pe['ActorInput']}")
    return diffs


def test_python_layout_matches_the_rust_source():
    rust = rust_constants(CORE)
    # The parser sees every constant (a parser that finds nothing would pass vacuously).
    assert len(rust) >= 60 and "config::NETWORKS" in rust and "capacity::MAX_INT8_INPUT" in rust, sorted(rust)
    assert rust_enums(CORE)["Activation"]["names"]["Silu"] == "silu"
    assert differences(CORE) == []


def _copy(tmp_path: Path) -> Path:
    core = tmp_path / "src"
    (core / "weight_file").mkdir(parents=True)
    shutil.copy(CORE / LAYOUT_RS, core / LAYOUT_RS)
    shutil.copy(CORE / CAPACITY_RS, core / CAPACITY_RS)
    return core


@pytest.mark.parametrize(
    "file, old, new, expect",
    [
        (LAYOUT_RS, "pub const CONFIG_LEN: usize = 440;", "pub const CONFIG_LEN: usize = 444;", "CONFIG_LEN: Rust 444"),
        (LAYOUT_RS, "pub const SCALE_OFFSET: usize = 80;", "pub const SCALE_OFFSET: usize = 88;", "SCALE_OFFSET"),
        (LAYOUT_RS, "pub const OBS_TERMS: usize = 104;", "pub const OBS_TERMS: usize = 108;", "config::OBS_TERMS"),
        (LAYOUT_RS, 'pub const MAGIC: [u8; 8] = *b"DFWEIGHT";', 'pub const MAGIC: [u8; 8] = *b"DFWEIGHX";', "MAGIC"),
        (CAPACITY_RS, "pub const MAX_INT8_INPUT: usize = 1024;", "pub const MAX_INT8_INPUT: usize = 512;", "MAX_INT8"),
        (CAPACITY_RS, "pub const MAX_WIDTH: usize = 1024;", "pub const MAX_WIDTH: usize = 2048;", "MAX_WIDTH"),
        (LAYOUT_RS, "Silu = 4,", "Silu = 5,", "enum Activation"),
        (LAYOUT_RS, "Self::GoalPosition => 2,", "Self::GoalPosition => 3,", "ObsTermKind sizes"),
        (LAYOUT_RS, "    /// `[u8; 48]` name", "    pub const NEW_FIELD: usize = 90;\n    /// `[u8; 48]` name", "NEW"),
    ],
)
def test_a_modified_rust_copy_is_caught(tmp_path, file, old, new, expect):
    core = _copy(tmp_path)
    text = (core / file).read_text()
    assert text.count(old) == 1, old
    (core / file).write_text(text.replace(old, new))
    diffs = differences(core)
    assert len(diffs) == 1 and expect in diffs[0], diffs
