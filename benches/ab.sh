#!/bin/bash
# Interleaved A/B of profile_step builds: every configuration on every build, round after
# round, so the host's drift hits all alike; prints the median wall ns per particle-step of
# each (configuration, build) and every round's figure; with two builds also the median of
# the per-round ratios.
#
#   benches/ab.sh ROUNDS "N STEPS INTEGRATOR [KERNELS] [KEY=VALUE]..." ... -- BIN BIN ...
#   e.g. benches/ab.sh 15 "10000 2000 gear5" "10000 2000 verlet" -- /tmp/old/profile_step target/release/examples/profile_step
set -u
rounds=$1; shift
cfgs=(); while [ "$1" != "--" ]; do cfgs+=("$1"); shift; done; shift
bins=("$@")
out=$(mktemp)
for r in $(seq "$rounds"); do for c in "${cfgs[@]}"; do for b in "${bins[@]}"; do
  v=$($b $c | grep -o '[0-9.]* ns per' | cut -d' ' -f1); echo "$b|$c|$v" >> "$out"
done; done; done
python3 - "$out" <<'PY'
import sys, statistics, collections
d = collections.defaultdict(list)
for line in open(sys.argv[1]):
    b, c, v = line.strip().split('|')
    d[(c, b)].append(float(v))
for (c, b), v in sorted(d.items()):
    print(f"{c:40s} {b:40s} median {statistics.median(v):6.2f}  all {' '.join(f'{x:.2f}' for x in v)}")
# With two builds, each round's ratio (second / first) cancels most of the host's drift.
bins = list(dict.fromkeys(b for _, b in d))
if len(bins) == 2:
    for c in dict.fromkeys(c for c, _ in d):
        r = [y / x for x, y in zip(d[(c, bins[0])], d[(c, bins[1])])]
        print(f"{c:40s} second / first per round: median {statistics.median(r):.3f}  all {' '.join(f'{x:.2f}' for x in r)}")
PY
rm -f "$out"
