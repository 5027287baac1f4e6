#!/bin/bash
# Interleaved A/B of two control-cli builds on a whole headless run (engine, state
# conversion, analysis; no figures): both builds run the scene round after round, so the
# host's drift hits both alike; prints each build's median `wall_seconds` (summary.json,
# the stepping loop without start-up and output) and the median of the per-round ratios
# (second / first). Every round's summary must agree between the builds but for timings,
# or the script stops: an optimisation that changes the results is not one.
#
#   benches/ab_run.sh ROUNDS SCENE BIN_A BIN_B [RUN ARGS...]
#   e.g. benches/ab_run.sh 9 scenes/fig1b.toml /tmp/old/control-cli target/release/control-cli --set run.integrator=verlet --no-energy-ledger
set -eu
rounds=$1; scene=$2; a=$3; b=$4; shift 4
dir=$(mktemp -d)
for r in $(seq "$rounds"); do
  for k in a b; do
    bin=$a; [ $k = b ] && bin=$b
    "$bin" run "$scene" --out "$dir/$k" --no-figures --force "$@" >/dev/null 2>&1
  done
  python3 - "$dir" <<'PY' >> "$dir/rounds"
import json, sys
d = sys.argv[1]
s = [json.load(open(f"{d}/{k}/summary.json")) for k in "ab"]
t = [x.pop("wall_seconds") for x in s]
for x in s:
    x.pop("particle_steps_per_second")
if s[0] != s[1]:
    sys.exit("the two builds' summaries differ (but for timings)")
print(t[0], t[1])
PY
done
python3 - "$dir/rounds" <<'PY'
import statistics, sys
rows = [tuple(map(float, l.split())) for l in open(sys.argv[1])]
a = [r[0] for r in rows]; b = [r[1] for r in rows]; q = [y / x for x, y in rows]
print(f"first  median {statistics.median(a):.3f} s  all {' '.join(f'{x:.3f}' for x in a)}")
print(f"second median {statistics.median(b):.3f} s  all {' '.join(f'{x:.3f}' for x in b)}")
print(f"second / first per round: median {statistics.median(q):.3f}  all {' '.join(f'{x:.2f}' for x in q)}")
PY
rm -rf "$dir"
