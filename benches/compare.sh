#!/bin/bash
# The interleaved cost table of BENCHMARKS.md ("Engine: performance"): our engine
# (`profile_step`, one or more builds) on the Fig. 3d wall scene, rounds of every
# configuration one after the other so that the machine's drift hits all of them alike; then
# N = 10^6 with peak RSS, and the Fig. 1 scene headless. Medians: python3
# benches/compare_table.py OUT. The comparison with LAMMPS is benches/lammps_harness.py
# (both codes from one settled bed, LAMMPS at its best settings, its diagnostics checked).
#
#   cargo build --release -p sim-node --example profile_step && cargo build --release -p control-cli
#   benches/compare.sh [OUT] [ROUNDS]        (default /tmp/compare.txt, 3 rounds; ~15 min)
#
# OURS="name=path ..." compares several builds (default: now=target/release/examples/profile_step);
# CLI="name=path ..." the same for control-cli (default: now=target/release/control-cli).
set -u
cd "$(dirname "$0")/.."
out=${1:-/tmp/compare.txt}
rounds=${2:-3}
OURS=${OURS:-now=target/release/examples/profile_step}
CLI=${CLI:-now=target/release/control-cli}
: > "$out"
for rep in $(seq "$rounds"); do
  # Every N measures the same window (2000 steps after 1500): the bed fluidises over the
  # first ~10^4 steps and a step costs more as it does.
  for spec in "200 2000" "10000 2000" "100000 2000"; do
    set -- $spec; n=$1; steps=$2
    for integ in verlet gear5; do
      for t in 1 2; do
        # Below 1024 particles per thread the engine runs one thread anyway.
        if [ "$n" = 200 ] && [ "$t" = 2 ]; then continue; fi
        for o in $OURS; do
          r=$(${o#*=} "$n" "$steps" "$integ" special threads=$t)
          echo "rep=$rep N=$n ${o%%=*} $integ t=$t :: $r" >> "$out"
        done
      done
    done
  done
done
# N = 10^6 (last build of OURS), each right after N = 10^4 of the same configuration.
last=${OURS##* }; name=${last%%=*}; bin=${last#*=}
for integ in verlet gear5; do
  for t in 1 2; do
    r=$($bin 10000 2000 $integ special threads=$t)
    echo "rep=big N=10000 ${name}@big $integ t=$t :: $r" >> "$out"
    r=$( { /usr/bin/time -f "RSS %M KB" $bin 1000000 2000 $integ special threads=$t; } 2>&1 | tr '\n' ' ')
    echo "rep=big N=1000000 $name $integ t=$t :: $r" >> "$out"
  done
done
# The Fig. 1 scene headless (0.7 s simulated), with and without the energy ledger, and the
# engine alone.
for rep in $(seq "$rounds"); do
  for c in $CLI; do
    for ledger in "" --no-energy-ledger; do
      # The scene's Gear, and velocity Verlet (the integrator of the issue's targets).
      for integ in gear5 verlet; do
        r=$( { /usr/bin/time -f "TIME %e wall %U user" ${c#*=} run scenes/fig1b.toml --out /tmp/compare-fig1 --no-figures --force --set run.integrator=$integ $ledger; } 2>&1 | grep -E "^TIME" | tr '\n' ' ')
        suffix=""; [ "$integ" = verlet ] && suffix="-verlet"
        echo "rep=$rep fig1${ledger:+-noledger}$suffix ${c%%=*} :: $r" >> "$out"
      done
    done
  done
  for integ in gear5 verlet; do
    r=$($bin 0 70000 $integ special scene=fig1b.toml)
    echo "rep=$rep fig1-engine $integ :: $r" >> "$out"
  done
done
echo DONE >> "$out"
