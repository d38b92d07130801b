#!/usr/bin/env bash
# Installs everything the tests need, idempotently: Debian packages
# (valgrind, qemu-user, the aarch64 cross linker, binutils and libc, gcc
# for the qemu instruction-count plugin), Rust targets
# (aarch64-unknown-linux-gnu, thumbv7em-none-eabihf), rustfmt and clippy,
# cargo-fuzz for the nightly toolchain, and a Python virtual environment
# (model_export with torch, the training extras (rsl_rl, tqdm, matplotlib), maturin). Safe to run on every CI run.
set -euo pipefail

need_apt=()
command -v valgrind >/dev/null || need_apt+=(valgrind)
command -v qemu-aarch64 >/dev/null || need_apt+=(qemu-user)
command -v aarch64-linux-gnu-gcc >/dev/null || need_apt+=(gcc-aarch64-linux-gnu)
command -v aarch64-linux-gnu-nm >/dev/null || need_apt+=(binutils-aarch64-linux-gnu)
command -v gcc >/dev/null || need_apt+=(gcc)
[ -e /usr/aarch64-linux-gnu/lib/libc.so.6 ] || need_apt+=(libc6-dev-arm64-cross)
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${need_apt[*]}"
  SUDO=""; [ "$(id -u)" = 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

installed_targets=$(rustup target list --installed)
for t in aarch64-unknown-linux-gnu thumbv7em-none-eabihf; do
  grep -qx "$t" <<<"$installed_targets" || { echo "setup: rustup target add $t"; rustup target add "$t"; }
done
rustup component list --installed | grep -q '^rustfmt' || rustup component add rustfmt
rustup component list --installed | grep -q '^clippy' || rustup component add clippy

if rustup toolchain list | grep -q '^nightly'; then
  # cargo-fuzz pinned to the version that last passed CI (0.13.2, 2026-12-19).
  command -v cargo-fuzz >/dev/null || { echo "setup: cargo install cargo-fuzz 0.13.2"; cargo install cargo-fuzz --version 0.13.2 --locked -q; }
else
  echo "setup: WARNING: no nightly toolchain; the fuzz smoke run will be skipped"
fi
# Python: a virtual environment outside the clone (reused across runs; torch
# from PyPI is large), with model_export installed in editable mode.
VENV="${DREAMFLOW_VENV:-$HOME/.cache/dreamflow/venv}"
# Versions pinned by tools/ci/python-constraints.txt (the set that last
# passed CI, pip's own included), ranges by model_export/pyproject.toml.
CONSTRAINTS="tools/ci/python-constraints.txt"
if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating Python virtual environment $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q -c "$CONSTRAINTS" --upgrade pip
fi
echo "setup: pip install -e model_export[torch,onnx,dev,train] into $VENV (constraints: $CONSTRAINTS)"
"$VENV/bin/pip" install -q -c "$CONSTRAINTS" -e "model_export[torch,onnx,dev,train]"
# maturin builds the simulator's Python bindings (tools/sim/python).
"$VENV/bin/python" -c 'import maturin' 2>/dev/null || {
  echo "setup: pip install maturin into $VENV"
  "$VENV/bin/pip" install -q -c "$CONSTRAINTS" "maturin>=1.5,<2"
}
echo "setup: ok"
