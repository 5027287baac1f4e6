"""Medians of a benches/compare.sh run: python3 benches/compare_table.py /tmp/compare.txt

Prints, per configuration, the median wall and CPU ns per particle-step (LAMMPS: loop time
per atom-step, CPU = wall x CPU use x ranks), the runs themselves and the peak RSS in MB;
for the Fig. 1 lines, seconds wall and user.
"""
import collections
import re
import statistics as st
import sys

runs = collections.defaultdict(list)
rss = collections.defaultdict(list)
for line in open(sys.argv[1] if len(sys.argv) > 1 else "/tmp/compare.txt"):
    if " :: " not in line:
        continue
    head, r = line.split(" :: ", 1)
    key = tuple(head.split()[1:])
    if "lammps" in key:
        loops = re.findall(
            r"Loop time of ([\d.]+) on (\d+) procs for (\d+) steps with (\d+) atoms ([\d.]+)% CPU", r
        )
        if not loops:
            continue
        t, ranks, steps, atoms, cpu = loops[-1]
        wall = float(t) * 1e9 / int(steps) / int(atoms)
        runs[key].append((wall, wall * float(cpu) / 100 * int(ranks)))
    elif (m := re.search(r"TIME ([\d.]+) wall ([\d.]+) user", r)):
        runs[key].append((float(m.group(1)), float(m.group(2))))
    elif (m := re.search(r"([\d.]+) ns per particle-step.*?([\d.]+) CPU-ns", r)):
        runs[key].append((float(m.group(1)), float(m.group(2))))
        if (k := re.search(r"RSS (\d+) KB", r)):
            rss[key].append(int(k.group(1)) / 1024)


def order(key):
    n = re.match(r"N=(\d+)", key[0])
    return (0, int(n.group(1)), key[1:]) if n else (1, 0, key)


for key in sorted(runs, key=order):
    v = runs[key]
    wall, cpu = st.median(x[0] for x in v), st.median(x[1] for x in v)
    extra = " RSS %.0f MB" % max(rss[key]) if rss[key] else ""
    each = " ".join("%.2f" % x[0] for x in v)
    print("%-34s wall %7.2f  cpu %7.2f  [%s]%s" % (" ".join(key), wall, cpu, each, extra))
