#!/usr/bin/env bash
# The dependency check of docs/architecture.md: reads the table between
# `<!-- allowed-deps: begin -->` and `<!-- allowed-deps: end -->` and fails
# (exit 1, every violation printed) when
#   - a workspace crate (or the Python wheel's crate) is not in the table;
#   - a crate's normal dependencies (`cargo tree -e normal --depth 1`)
#     include a workspace crate its row does not allow, or, in a row with
#     an external list, any other crate outside that list;
#   - a shipped crate reaches dreamflow-testkit, dreamflow-bench or
#     dreamflow-firmware-tests anywhere in `cargo tree -e normal`.
# Extra cargo flags are passed to every `cargo tree` (CI: --locked).
set -euo pipefail
cd "$(dirname "$0")/../.."
doc=docs/architecture.md
test_only="dreamflow-testkit dreamflow-bench dreamflow-firmware-tests"
fail=0
bad() { echo "check-deps: FAIL: $*" >&2; fail=1; }

rows=$(sed -n '/<!-- allowed-deps: begin -->/,/<!-- allowed-deps: end -->/p' "$doc" \
  | grep '^| `' | tr -d '`' | sed 's/^| *//; s/ *|$//')
[ -n "$rows" ] || { echo "check-deps: no allowed-deps table in $doc" >&2; exit 1; }

# `cargo tree` for one crate of the table: the Python wheel is its own workspace.
tree() {
  local crate=$1 path=$2; shift 2
  if [ -f "$path/Cargo.toml" ] && grep -q '^\[workspace\]' "$path/Cargo.toml"; then
    cargo tree --manifest-path "$path/Cargo.toml" -p "$crate" "$@" "${CARGO_FLAGS[@]}"
  else
    cargo tree -p "$crate" "$@" "${CARGO_FLAGS[@]}"
  fi
}
CARGO_FLAGS=("$@")

listed=""
while IFS='|' read -r crate path shipped allowed external; do
  crate=$(xargs <<<"$crate"); path=$(xargs <<<"$path"); shipped=$(xargs <<<"$shipped")
  allowed=$(tr -d ' ' <<<"$allowed" | tr ',' ' '); external=$(tr -d ' ' <<<"$external" | tr ',' ' ')
  [ "$allowed" = none ] && allowed=""
  listed="$listed $crate"
  before=$fail; fail=0
  direct=$(tree "$crate" "$path" -e normal --depth 1 --prefix none | tail -n +2 | awk '{print $1}' | sort -u)
  for dep in $direct; do
    if [[ $dep == dreamflow-* ]]; then
      grep -qw -- "$dep" <<<"$allowed" || bad "$crate depends on $dep; $doc allows: ${allowed:-none}"
    elif [ "$external" != "*" ]; then
      grep -qw -- "$dep" <<<"$external" || bad "$crate depends on $dep; $doc allows external: $external"
    fi
  done
  if [ "$shipped" = yes ]; then
    whole=$(tree "$crate" "$path" -e normal --prefix none | awk '{print $1}' | sort -u)
    for t in $test_only; do
      grep -qx -- "$t" <<<"$whole" && bad "shipped crate $crate has $t in its normal dependency tree (cargo tree -p $crate -e normal -i $t)"
    done
  fi
  [ "$fail" = 0 ] && echo "check-deps: $crate: $(wc -w <<<"$direct") direct dependencies, all allowed"
  [ "$before" = 0 ] || fail=1
done <<<"$rows"

members=$(cargo tree --workspace --depth 0 -e normal --prefix none "${CARGO_FLAGS[@]}" | awk 'NF {print $1}')
for m in $members dreamflow-sim-py; do
  grep -qw -- "$m" <<<"$listed" || bad "crate $m is not in the table of $doc"
done

if [ "$fail" != 0 ]; then
  echo "check-deps: the dependencies disagree with $doc (fix the Cargo.toml, or the page if the design changed)" >&2
  exit 1
fi
echo "check-deps: all crates within $doc"
