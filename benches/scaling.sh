#!/bin/bash
# The issue's scaling target on its own (N = 10^6 within 1.3x of N = 10^4, ns per
# particle-step): ROUNDS rounds of N = 10^4, then 10^6, then 10^4 again, on the Fig. 3d wall
# scene in the window of BENCHMARKS.md's tables (2000 steps after the 1500-step warm-up),
# one thread (or THREADS). Each round's ratio divides the 10^6 figure by the mean of the two 10^4 runs
# around it, so a drift of the shared host over a round cancels to first order; the script
# prints the median of the rounds' ratios in wall time and in CPU time (the process's
# threads on a CPU, which leaves out the time other jobs held the core, not their share of
# the memory bus), and the peak RSS at 10^6.
#
#   cargo build --release -p sim-node --example profile_step
#   benches/scaling.sh [ROUNDS] [verlet|gear5] [THREADS] [BIN]   (default 9 rounds, verlet, 1 thread; ~30 s a round)
set -u
cd "$(dirname "$0")/.."
rounds=${1:-9}
integ=${2:-verlet}
threads=${3:-1}
bin=${4:-target/release/examples/profile_step}
out=$(mktemp)
for r in $(seq "$rounds"); do
  a=$("$bin" 10000 2000 "$integ" special threads="$threads" 2>/dev/null)
  b=$( { /usr/bin/time -f "RSS %M KB" "$bin" 1000000 2000 "$integ" special threads="$threads"; } 2>&1)
  c=$("$bin" 10000 2000 "$integ" special threads="$threads" 2>/dev/null)
  echo "$r|$a|$b|$c" | tr '\n' ' ' >> "$out"
  echo >> "$out"
done
python3 - "$out" "$integ" "$threads" <<'PY'
import re, statistics, sys
rows = []
for line in open(sys.argv[1]):
    wall = [float(x) for x in re.findall(r"([0-9.]+) ns per particle-step", line)]
    cpu = [float(x) for x in re.findall(r"([0-9.]+) CPU-ns per particle-step", line)]
    rss = re.findall(r"RSS ([0-9]+) KB", line)
    if len(wall) == 3 and len(cpu) == 3:
        rows.append((wall, cpu, int(rss[0]) if rss else 0))
print(f"{sys.argv[2]}, {sys.argv[3]} thread(s), {len(rows)} rounds: 10^4 / 10^6 / 10^4 ns per particle-step")
for k, (w, c, m) in enumerate(rows, 1):
    print(f"  round {k}: wall {w[0]:.2f} / {w[1]:.2f} / {w[2]:.2f} -> {w[1] / ((w[0] + w[2]) / 2):.3f};"
          f"  cpu {c[0]:.2f} / {c[1]:.2f} / {c[2]:.2f} -> {c[1] / ((c[0] + c[2]) / 2):.3f};  RSS {m / 1024:.0f} MB")
for name, i in (("wall", 0), ("cpu", 1)):
    ratios = [r[i][1] / ((r[i][0] + r[i][2]) / 2) for r in rows]
    small = [x for r in rows for x in (r[i][0], r[i][2])]
    big = [r[i][1] for r in rows]
    print(f"{name}: 10^6 / 10^4 median of rounds {statistics.median(ratios):.3f} "
          f"(min {min(ratios):.3f}, max {max(ratios):.3f}); medians 10^4 {statistics.median(small):.2f}, "
          f"10^6 {statistics.median(big):.2f} ns -> {statistics.median(big) / statistics.median(small):.3f}")
print(f"peak RSS at 10^6: median {statistics.median(r[2] for r in rows) / 1024:.0f} MB")
PY
rm -f "$out"
