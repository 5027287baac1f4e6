#!/usr/bin/env bash
# Zero cost when off: a scene without rotation runs the same kernel, the same bits and the same
# instructions, on two commits (docs/model.md §6, §9).
#
#   benches/zero_cost.sh [BASE] [NEW] [N] [STEPS]
#
# BASE defaults to 3e0b8cd, the last commit before the frictional path (docs/model.md §9)
# was merged; NEW to HEAD. Each commit is extracted with `git archive` into
# target/zero-cost/src-COMMIT and its `profile_step` example built in release mode, sharing
# this worktree's target/ for the dependencies. Cargo names a workspace crate's artifacts
# and fingerprints alike wherever the workspace lies, so the workspace crates' artifacts are
# cleaned before each build (the commits take turns in them) and once more at the end (the
# worktree's next build then compiles its own sources again). Each binary is then run under callgrind on the paper's wall scene
# (scenes/fig3d.toml, N grains, N/10 d0 wide, 1500 warm-up steps and STEPS more) with both
# integrators. Callgrind counts instructions exactly, so a rerun gives the same figures on
# any load. It prints, per integrator, the instructions of each commit (the whole program
# and `Simulation::run`'s inclusive share) and their ratio, and the final state's checksum
# of each (which must be equal); it exits 1 if the checksums differ or the instructions of
# `Simulation::run` differ by more than 1 %.
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
BASE=${1:-3e0b8cd}
NEW=${2:-HEAD}
N=${3:-2000}
STEPS=${4:-500}
command -v valgrind >/dev/null || { echo "zero_cost: valgrind is missing: apt-get install -y valgrind" >&2; exit 2; }
WORK="$ROOT/target/zero-cost"
mkdir -p "$WORK"
clean() { (cd "${1:-$ROOT}" && CARGO_TARGET_DIR="$ROOT/target" cargo clean -q --release -p sim-node -p msgs); }
trap clean EXIT

build() { # rev -> path of its profile_step binary
  local rev dir
  rev=$(git -C "$ROOT" rev-parse --short "$1")
  dir="$WORK/src-$rev"
  rm -rf "$dir" && mkdir -p "$dir"
  git -C "$ROOT" archive "$rev" | tar -x -C "$dir"
  clean "$dir"
  (cd "$dir" && CARGO_TARGET_DIR="$ROOT/target" nice -n 10 cargo build --release -q -p sim-node --example profile_step) >&2
  cp "$ROOT/target/release/examples/profile_step" "$WORK/profile_step-$rev"
  echo "$WORK/profile_step-$rev"
}

OLD_BIN=$(build "$BASE")
NEW_BIN=$(build "$NEW")
status=0
for integ in verlet gear5; do
  declare -A total run sum
  for who in old new; do
    bin=$OLD_BIN; [ $who = new ] && bin=$NEW_BIN
    out="$WORK/cg-$who-$integ"
    line=$(valgrind --tool=callgrind --callgrind-out-file="$out" "$bin" "$N" "$STEPS" "$integ" special 2>/dev/null)
    sum[$who]=$(echo "$line" | sed -n 's/.*state \([0-9a-f]*\).*/\1/p')
    total[$who]=$(callgrind_annotate "$out" 2>/dev/null | sed -n 's/^\([0-9,]*\) .*PROGRAM TOTALS.*/\1/p' | tr -d ,)
    run[$who]=$(callgrind_annotate --inclusive=yes "$out" 2>/dev/null \
      | awk '/Simulation::run / && !f {print $1; f = 1}' | tr -d ,)
  done
  ratio=$(python3 -c "print('%.5f' % (${run[new]} / ${run[old]}))")
  tratio=$(python3 -c "print('%.5f' % (${total[new]} / ${total[old]}))")
  echo "$integ, N=$N, 1500 + $STEPS steps: Simulation::run $BASE ${run[old]} instructions, $NEW ${run[new]} (ratio $ratio); whole program ${total[old]}, ${total[new]} (ratio $tratio); state $BASE ${sum[old]}, $NEW ${sum[new]}"
  if [ "${sum[old]}" != "${sum[new]}" ]; then
    echo "zero_cost: $integ: the final states differ" >&2; status=1
  fi
  if ! python3 -c "import sys; sys.exit(0 if abs($ratio - 1) <= 0.01 else 1)"; then
    echo "zero_cost: $integ: Simulation::run's instructions differ by more than 1 %" >&2; status=1
  fi
  unset total run sum
done
exit $status
