"""Medians of a benches/compare.sh run: python3 benches/compare_table.py /tmp/compare.txt

Prints, per configuration, the median wall and CPU ns per particle-step, the runs themselves
and the peak RSS in MB; for the Fig. 1 lines, seconds wall and user. Then the ratios that
BENCHMARKS.md quotes, each the median of per-round ratios (the rounds share the host's
drift; a ratio of medians would not): two threads against one, Gear against Verlet, and
every build against the first one named. The comparison with LAMMPS is
benches/lammps_harness.py.
"""
import collections
import re
import statistics as st
import sys

runs = collections.defaultdict(list)
rss = collections.defaultdict(list)
by_round = collections.defaultdict(dict)  # key -> {round: wall}
builds = []
for line in open(sys.argv[1] if len(sys.argv) > 1 else "/tmp/compare.txt"):
    if " :: " not in line:
        continue
    head, r = line.split(" :: ", 1)
    rep = head.split()[0]
    key = tuple(head.split()[1:])
    if (m := re.search(r"TIME ([\d.]+) wall ([\d.]+) user", r)):
        runs[key].append((float(m.group(1)), float(m.group(2))))
    elif (m := re.search(r"([\d.]+) ns per particle-step.*?([\d.]+) CPU-ns", r)):
        runs[key].append((float(m.group(1)), float(m.group(2))))
        by_round[key][rep] = float(m.group(1))
        if len(key) == 4 and key[1] not in builds and "@" not in key[1]:
            builds.append(key[1])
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


def ratio(a, b):
    """Median over the rounds both ran of a / b, and the single ratios."""
    ra, rb = by_round.get(a, {}), by_round.get(b, {})
    each = [ra[k] / rb[k] for k in ra if k in rb and rb[k] > 0]
    return (st.median(each), each) if each else None


def show(label, r):
    if r:
        print("%-44s %5.2f  [%s]" % (label, r[0], " ".join("%.2f" % x for x in r[1])))


sizes = sorted({int(k[0][2:]) for k in by_round if k[0].startswith("N=")})
print()
print("Medians of per-round ratios")
for n in sizes:
    ns = "N=%d" % n
    for b in builds:
        for i in ("verlet", "gear5"):
            show("%s %s %s two threads: speed-up" % (ns, b, i),
                 ratio((ns, b, i, "t=1"), (ns, b, i, "t=2")))
        for t in ("t=1", "t=2"):
            show("%s %s %s: Gear / Verlet" % (ns, b, t),
                 ratio((ns, b, "gear5", t), (ns, b, "verlet", t)))
    for b in builds[1:]:
        for i in ("verlet", "gear5"):
            for t in ("t=1", "t=2"):
                show("%s %s %s %s: / %s" % (ns, b, i, t, builds[0]),
                     ratio((ns, b, i, t), (ns, builds[0], i, t)))
