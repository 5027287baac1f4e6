#!/usr/bin/env python3
"""This engine against LAMMPS on one steady vibrated bed, LAMMPS at its best settings.

    cargo build --release -p sim-node --example lammps_bed
    python3 benches/lammps_harness.py [--sizes 200,10000,100000] [--two-ranks 10000]
                                      [--reading A] [--rounds 5] [--rounds-large 3] [--json OUT.json]
                                      [--friction [--mu 0.5] [--kt-ratio 0.2857] [--damping-t 0]]

The scene is the Fig. 3d wall scene (docs/model.md §2-§3), monodisperse (the only case where
LAMMPS's gran/hooke, whose dashpot carries the pair's effective mass, is this engine's
per-mass law), velocity Verlet, 2000 steps per cycle, N/10 d0 wide. What it does, in order:

1. Physics: a head-on pair and a disk against a wall in both codes; the restitution
   coefficients must agree with each other and with docs/model.md §3 within 2.5 γ h (the
   bound of §7 for a touch anywhere within a step).
2. Per N: this engine settles the bed from its rows (`lammps_bed settle`), writes the state
   as a LAMMPS data file at the bottom of the plate's stroke, and runs on from it for the
   window the timed runs cover: the reference. Both codes then start every run from that
   file (LAMMPS by read_data, each grain given the mass m0 of a d0 disk).
3. A sweep of LAMMPS's settings on that bed (skin, neigh_modify every, newton, atom sort,
   nve or nve/sphere, fix enforce2d or not; with two ranks also the processor grid and
   binding); the fastest with no dangerous build wins.
4. Interleaved rounds: this engine on one thread, LAMMPS on one rank (and two threads
   against two ranks for --two-ranks sizes), each from the data file, a short untimed
   warm-up, then the timed window, both sampling the kinetic energy per grain and the
   centre-of-mass height on the same steps.

Every LAMMPS run must show its masses are m0, its starting kinetic energy is the engine's,
no dangerous neighbour-list build, and a plausible count of listed neighbours per atom; every
timed window of either code must agree with the reference (kinetic energy per grain within
--ke-tolerance, centre-of-mass height within --com-tolerance d0). Any failure is printed and
the harness exits with status 1 after the table. It prints, per N, ns per particle-step of
both codes (medians over the rounds), the median of the per-round ratios LAMMPS / engine,
LAMMPS's diagnostics of every run and the exact commands.

With --friction the same bed runs with Coulomb friction on both sides (docs/model.md §9): the
engine with `[friction]` μ, k_t/Y and γ_t alike for pairs, walls and plate (its frictional
path, scalar and on one thread), LAMMPS with `pair_style gran/hooke/history` and `fix
wall/gran hooke/history`, mapped as benches/lammps/model.lmp states (docs/model.md §9.5: kt =
m0 k_t, gammat = 2 γ_t for a pair and γ_t at a boundary, xmu = μ) and `fix nve/sphere disc`
(I = ½ m r²). The bed is settled with friction; the data file carries no spin, so both codes
start with ω = 0 and no springs. The timed windows must also agree on the mean |ω|
(--omega-tolerance). No two-rank rounds: the frictional path runs on one thread.
"""
import argparse
import json
import math
import os
import re
import shutil
import statistics as st
import subprocess
import sys
import tempfile

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
LAMMPS_DIR = os.path.join(HERE, "lammps")
READINGS = {"C": (5.0e6, 500.0), "A": (5.0e7, 5000.0)}  # Y (1/s²), γ (1/s): docs/model.md §3
STEPS_PER_CYCLE = 2000
FREQUENCY = 100.0
DT = 1.0 / (STEPS_PER_CYCLE * FREQUENCY)
SAMPLE = 100  # steps between samples of the kinetic energy and the centre of mass
# Listed neighbours per atom a dense or fluidised monodisperse 2D bed can have: at least the
# pairs the engine lists with its smaller skin; at most six, all the touching neighbours of
# a hexagonal packing (a half list holds three of them; a skin up to 0.6 d0 reaches no
# second shell, at √3 d0).
MAX_NEIGHS = 6.0

failures = []


def fail(msg):
    failures.append(msg)
    print("FAIL: " + msg, file=sys.stderr, flush=True)


def die(msg):
    print("lammps_harness: " + msg, file=sys.stderr)
    sys.exit(2)


def load():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


QUICK = False


def window_steps(n):
    """Timed steps per round: ten cycles, about one flight of the bed (at Γ = 19.7 the bed
    leaves the plate for several cycles, so a shorter window times one phase of its flight);
    fifty up to 1000 grains, where ten cost the engine a few scheduler time slices; two with
    --quick."""
    return (2 if QUICK else 50 if n <= 1000 else 10) * STEPS_PER_CYCLE


def cpu_ns(r):
    """LAMMPS's CPU ns per particle-step, all ranks together (as the engine's counts all its
    threads): wall time times its "% CPU use" (the share of the loop each rank ran) times
    the ranks; on one rank what a quiet host would give, and what the sweep ranks by."""
    return ns_per_particle_step(r) * r.get("cpu_percent", 100.0) / 100.0 * r.get("ranks", 1)


def run(cmd, what):
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        die("%s failed (exit %d): %s\n%s%s" % (what, p.returncode, " ".join(cmd), p.stdout[-2000:], p.stderr[-2000:]))
    return p.stdout


FRICTION = {}  # the engine's [friction] scene keys, with --friction


def ours(bin_, mode, **kv):
    cmd = [bin_, mode] + ["%s=%s" % (k, v) for k, v in list(kv.items()) + list(FRICTION.items())]
    out = run(cmd, "the engine (%s)" % mode)
    r = json.loads(out.strip().splitlines()[-1])
    r["command"] = " ".join(cmd)
    return r


class Lammps:
    def __init__(self, lmp, mpirun, work):
        self.lmp, self.mpirun, self.work, self.count = lmp, mpirun, work, 0

    def command(self, script, ranks, settings, variables):
        cmd = [self.lmp]
        if ranks > 1:
            bind = settings.get("bind", "core")
            cmd = [self.mpirun, "--allow-run-as-root", "--oversubscribe", "--bind-to", bind, "-np", str(ranks)] + cmd
        cmd += ["-in", os.path.join(LAMMPS_DIR, script), "-screen", "none", "-var", "dir", LAMMPS_DIR]
        for k, v in list(variables.items()) + [(k, v) for k, v in settings.items() if k != "bind"]:
            cmd += ["-var", k, str(v)]
        return cmd

    def go(self, script, ranks, settings, variables):
        self.count += 1
        log = os.path.join(self.work, "log.%d.lammps" % self.count)
        cmd = self.command(script, ranks, settings, variables) + ["-log", log]
        p = subprocess.run(cmd, capture_output=True, text=True)
        text = open(log).read() if os.path.exists(log) else ""
        shown = " ".join("'%s'" % c if " " in c or "*" in c else c for c in cmd)
        r = parse_log(text)
        r["command"], r["log"] = shown, log
        if p.returncode != 0 or "ERROR" in text:
            errors = [l for l in text.splitlines() if "ERROR" in l] or (p.stderr or p.stdout).splitlines()[-5:]
            r["error"] = "; ".join(errors) or "exit %d" % p.returncode
        return r


def parse_log(text):
    """The timed run's figures and diagnostics: the last run block of a LAMMPS log."""
    r = {}
    loops = re.findall(r"Loop time of ([\d.e+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", text)
    if loops:
        t, procs, steps, atoms = loops[-1]
        r.update(loop_s=float(t), ranks=int(procs), steps=int(steps), atoms=int(atoms))
    cpu = re.findall(r"([\d.]+)% CPU use with", text)
    if cpu:
        r["cpu_percent"] = float(cpu[-1])
    for key, pat in (("neighs_per_atom", r"Ave neighs/atom = ([\d.e+-]+)"),
                     ("builds", r"Neighbor list builds = (\d+)"),
                     ("dangerous", r"Dangerous builds = (\d+)")):
        v = re.findall(pat, text)
        if v:
            r[key] = float(v[-1]) if key == "neighs_per_atom" else int(v[-1])
    # The timed run's breakdown: the last table of "Section |  min time | ... | %total".
    last = text.rfind("Section |")
    if last >= 0:
        for sec in ("Pair", "Neigh", "Comm", "Modify", "Output", "Other"):
            m = re.search(r"^%s\s*\|.*\|\s*([\d.]+)\s*$" % sec, text[last:], re.M)
            if m:
                r.setdefault("percent", {})[sec.lower()] = float(m.group(1))
    for tag in ("LMP_START", "LMP_END", "LMP_RESTITUTION"):
        m = re.findall(tag + r" (.*)", text)
        if m:
            r[tag.lower()[4:]] = {k: float(v) for k, v in re.findall(r"(\w+)=([-\d.e+]+)", m[-1])}
    v = re.search(r"LAMMPS \((.*?)\)", text)
    if v:
        r["version"] = v.group(1)
    return r


def ns_per_particle_step(r):
    return r["loop_s"] * 1e9 / (r["steps"] * r["atoms"])


def check_lammps(r, n, ours_run, label):
    """Everything that shows a LAMMPS input is not the bed the engine runs."""
    ok = True
    start = r.get("start", {})
    if "mass_per_m0" in start and abs(start["mass_per_m0"] - 1) > 1e-9:
        fail("%s: LAMMPS's grains weigh %.4g m0, not m0 (the engine's mass of a d0 disk); "
             "in 2D `set density` gives spheres' 4/3 π r³ ρ, set the mass per atom" % (label, start["mass_per_m0"]))
        ok = False
    if "error" in r:
        fail("%s: LAMMPS stopped: %s (log %s)" % (label, r["error"], r.get("log")))
        return False
    if r.get("atoms") != n:
        fail("%s: LAMMPS ended with %s atoms of %d" % (label, r.get("atoms"), n))
        ok = False
    if "mass_per_m0" not in start:
        fail("%s: LAMMPS's log has no LMP_START line (log %s)" % (label, r.get("log")))
        ok = False
    ke0 = ours_run["ke_start"]
    if abs(start.get("ke_per_grain", 0) - ke0) > 1e-7 * abs(ke0):
        fail("%s: LAMMPS starts with kinetic energy %.6g per grain, the engine with %.6g: "
             "not the same state or not the same masses" % (label, start.get("ke_per_grain", 0), ke0))
        ok = False
    if r.get("dangerous", 1) > 0:
        fail("%s: %s dangerous neighbour-list builds in %s: the list missed contacts "
             "(a larger skin or a smaller neigh_modify every)" % (label, r.get("dangerous"), r.get("builds")))
        ok = False
    lo = 0.9 * ours_run["pairs_per_particle"]
    neighs = r.get("neighs_per_atom", 0)
    if not lo <= neighs <= MAX_NEIGHS:
        fail("%s: %.3g listed neighbours per atom, outside [%.3g, %.3g] (the engine lists %.3g pairs per "
             "particle with a smaller skin): the bed is not the settled one" % (label, neighs, lo, MAX_NEIGHS, ours_run["pairs_per_particle"]))
        ok = False
    return ok


def check_state(ke, com, ref, args, label, omega=None, omega_ref=None):
    """A timed window in the reference's steady state; with friction also the mean |ω|
    against the engine's own window of the same round (the reference's spins, settled from
    the rows, start the window warmer than a start from ω = 0)."""
    ok = True
    if omega is not None and omega_ref is not None:
        if not (omega_ref > 0 and abs(omega - omega_ref) <= args.omega_tolerance * omega_ref):
            fail("%s: mean |ω| %.4g rad/s, the engine's %.4g (tolerance %.0f %%): the tangential laws "
                 "are not mapped alike" % (label, omega, omega_ref, 100 * args.omega_tolerance))
            ok = False
    tol = args.ke_tolerance_small if ref["n"] <= 1000 else args.ke_tolerance
    if not abs(ke - ref["ke_per_grain"]) <= tol * ref["ke_per_grain"]:
        fail("%s: kinetic energy per grain %.4g m0·m²/s², the reference %.4g (tolerance %.0f %%)"
             % (label, ke, ref["ke_per_grain"], 100 * tol))
        ok = False
    if not abs(com - ref["com_height_d0"]) <= args.com_tolerance:
        fail("%s: centre of mass %.3f d0 above the plate's line, the reference %.3f (tolerance %.2f d0)"
             % (label, com, ref["com_height_d0"], args.com_tolerance))
        ok = False
    return ok


def restitution(args, bin_, lmp, work):
    y, gamma = READINGS[args.reading]
    data = os.path.join(work, "restitution.data")
    o = ours(bin_, "restitution", reading=args.reading, out=data)
    l = lmp.go("in.restitution", 1, {}, {"data": data, "Y": y, "gam": gamma, "mass": args.mass})
    tol = 2.5 * gamma * DT
    pair_exact = math.exp(-gamma * math.pi / math.sqrt(2 * y - gamma**2))
    wall_exact = math.exp(-gamma * math.pi / math.sqrt(y - gamma**2 / 4) / 2)
    out = {"engine": o, "lammps": l, "tolerance": tol, "e_pair_model": pair_exact, "e_wall_model": wall_exact}
    if "error" in l:
        fail("restitution: LAMMPS stopped: %s" % l["error"])
        return out
    v = l["restitution"]
    out["lammps_e_pair"] = (v["v3"] - v["v2"]) / (2 * o["speed_m_s"])
    out["lammps_e_wall"] = v["v1"] / o["speed_m_s"]
    for what, exact in (("pair", pair_exact), ("wall", wall_exact)):
        e_o, e_l = o["e_" + what], out["lammps_e_" + what]
        print("restitution %-4s engine %.4f  LAMMPS %.4f  docs/model.md §3 %.4f  (tolerance %.4f)"
              % (what, e_o, e_l, exact, tol))
        if abs(e_o - e_l) > tol or abs(e_l - exact) > tol or abs(e_o - exact) > tol:
            fail("restitution (%s): engine %.4f, LAMMPS %.4f, model %.4f differ by more than %.4f: "
                 "the contact laws are not mapped alike" % (what, e_o, e_l, exact, tol))
    return out


def sweep_space(n, ranks, quick, friction=False):
    """Settings tried, in order; each later group starts from the best so far. With friction
    plain nve is left out: it does not integrate the spins."""
    if quick:
        return [[{"skin": s} for s in (0.3, 0.5)]] if ranks == 1 else [[{"newton": "off"}]]
    if ranks == 1:
        # 0.6 d0 and every 40 steps bracket the optimum, which lies at 0.3-0.5 d0 and every
        # 10-20. Above 2·10^4 grains a run costs seconds: the list checks every step or
        # every five, never faster at smaller N, are left out.
        everies = (1, 5, 10, 20, 40) if n <= 20000 else (10, 20, 40)
        return [
            [{"skin": s, "every": e} for s in (0.3, 0.4, 0.5, 0.6) for e in everies],
            [{"newton": "off"}],
            [{"sort": 0}, {"sort": 100}],
            [{"flat": "no"}],
        ] + ([] if friction else [[{"integ": "nve"}]])
    return [
        [{"newton": "off"}],
        [{"procs": "2 1 1"}],
        [{"every": e} for e in (5, 20)],
        [{"bind": "none"}],
    ]


BASE = {"skin": 0.4, "every": 10, "newton": "on", "sort": 1000, "integ": "nve/sphere", "flat": "yes", "procs": "* * *"}


def sweep(args, lmp, n, ranks, data, ref_run, start):
    """Greedy search: each group's candidates against the best so far, `passes` times
    interleaved; a candidate's figure is its fastest pass, in CPU ns per particle-step on
    one rank (on a shared host the wall time of one short run says more about the
    neighbours' jobs), in wall ns on two (a rank waiting for the other polls, so its CPU
    time hides the wait)."""
    y, gamma = READINGS[args.reading]
    steps = min(window_steps(n), 4 * STEPS_PER_CYCLE if n <= 1000 else STEPS_PER_CYCLE if n <= 20000
                else STEPS_PER_CYCLE // 2)
    variables = lammps_variables(args, data, steps)
    best, best_ns, rows = dict(start), None, []
    passes = 1 if n > 20000 or args.quick else 2
    for group in sweep_space(n, ranks, args.quick, args.friction):
        cands = [dict(best)] + [dict(best, **c) for c in group]
        times = [[] for _ in cands]
        for _ in range(passes):
            for i, c in enumerate(cands):
                r = lmp.go("in.bed", ranks, c, variables)
                ok = "error" not in r and r.get("dangerous", 1) == 0
                if ok:
                    times[i].append(cpu_ns(r) if ranks == 1 else ns_per_particle_step(r))
                rows.append((dict(c), r))
        scored = [(min(t), i) for i, t in enumerate(times) if t]
        if not scored:
            fail("sweep N=%d ranks=%d: no setting ran to its end without a dangerous build" % (n, ranks))
            break
        best_ns, i = min(scored)
        best = cands[i]
    print("\nsweep N=%d, %d rank(s), %d steps per run (ns per particle-step wall, CPU; builds, dangerous, "
          "neighbours/atom):" % (n, ranks, steps))
    for c, r in rows:
        desc = " ".join("%s=%s" % (k, c[k]) for k in sorted(c))
        if "error" in r:
            print("  %-75s error: %s" % (desc, r["error"][:80]))
        else:
            print("  %-75s %7.2f %7.2f  %5d %3d %6.3f" % (desc, ns_per_particle_step(r), cpu_ns(r), r.get("builds", -1),
                                                       r.get("dangerous", -1), r.get("neighs_per_atom", 0)))
    print("  best: %s (%.2f %s ns)" % (" ".join("%s=%s" % (k, best[k]) for k in sorted(best)), best_ns or float("nan"), "CPU" if ranks == 1 else "wall"))
    return best, [{"settings": c, "result": r} for c, r in rows]


def lammps_variables(args, data, steps):
    y, gamma = READINGS[args.reading]
    v = {"data": data, "Y": y, "gam": gamma, "warmup": 200, "steps": steps, "sample": SAMPLE, "mass": args.mass}
    if args.friction:
        v.update(mu=args.mu, ktr=args.kt_ratio, gt=args.damping_t)
    return v


def settle(args, bin_, n, work):
    data = os.path.join(work, "bed-%d-%s%s.data" % (n, args.reading, "-friction" if args.friction else ""))
    steps = window_steps(n)
    ref = ours(bin_, "settle", n=n, reading=args.reading, cycles=args.settle_cycles,
               average=steps // STEPS_PER_CYCLE, warmup=200, sample=SAMPLE, out=data)
    ke = ref["settling_ke_cycles"]
    print("\nN=%d: settled %d cycles from the rows (kinetic energy per grain, last 5 cycles: %s); "
          "reference over the timed window: %.4g m0·m²/s² per grain, centre of mass %.3f d0"
          % (n, args.settle_cycles, " ".join("%.3g" % x for x in ke[-5:]), ref["ke_per_grain"], ref["com_height_d0"]))
    return data, ref


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="200,10000,100000", help="N, comma-separated")
    ap.add_argument("--two-ranks", default=None,
                    help="sizes also timed with 2 threads / 2 ranks ('' for none; default 10000, none with --friction)")
    ap.add_argument("--friction", action="store_true",
                    help="Coulomb friction with rotation on both sides (gran/hooke/history; docs/model.md §9)")
    ap.add_argument("--mu", type=float, default=0.5, help="with --friction: μ of pairs, walls and plate")
    ap.add_argument("--kt-ratio", type=float, default=0.2857,
                    help="with --friction: k_t/Y of pairs, walls and plate (2/7, LAMMPS's default kt/kn)")
    ap.add_argument("--damping-t", type=float, default=0.0, help="with --friction: γ_t (1/s) of pairs, walls and plate")
    ap.add_argument("--omega-tolerance", type=float, default=0.15,
                    help="with --friction: relative, LAMMPS's mean |ω| per timed window against the engine's")
    ap.add_argument("--reading", default="A", choices=sorted(READINGS), help="Y and γ (docs/model.md §3)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--rounds-large", type=int, default=3, help="rounds for N > 20000 (a LAMMPS round of 10^5 grains takes about a minute)")
    ap.add_argument("--settle-cycles", type=int, default=20)
    ap.add_argument("--ke-tolerance", type=float, default=0.10, help="relative, per timed window")
    ap.add_argument("--ke-tolerance-small", type=float, default=0.15,
                    help="the same up to 1000 grains: their fifty-cycle windows outlast the trajectories' "
                         "agreement, and the mean of 200 grains fluctuates by about 10 %%")
    ap.add_argument("--com-tolerance", type=float, default=0.25, help="d0, per timed window")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/examples/lammps_bed"))
    ap.add_argument("--lmp", default="lmp")
    ap.add_argument("--mass", default="mass", choices=["mass", "density"],
                    help="how LAMMPS's input sets the grains' mass; density is the broken 2D input, which must fail")
    ap.add_argument("--settings", default="", help="skip the sweep: KEY=VALUE,... for one rank (e.g. skin=0.4,every=10)")
    ap.add_argument("--settings-two-ranks", default="", help="skip the two-rank sweep: KEY=VALUE,... (e.g. newton=off,bind=none)")
    ap.add_argument("--quick", action="store_true", help="short windows and a two-point sweep, for the test")
    ap.add_argument("--json", help="write every run, check and figure here")
    ap.add_argument("--work", help="folder for data files and LAMMPS logs (default: a temporary one)")
    args = ap.parse_args()
    if args.rounds < 1 or args.rounds_large < 1:
        die("--rounds and --rounds-large must be at least 1")
    if args.two_ranks is None:
        args.two_ranks = "" if args.friction else "10000"
    if args.friction:
        if args.two_ranks:
            die("--two-ranks with --friction: the frictional path runs on one thread; give --two-ranks ''")
        if not (args.mu > 0 and args.kt_ratio > 0 and args.damping_t >= 0):
            die("--friction needs --mu > 0, --kt-ratio > 0 (LAMMPS rescales its springs by 1/kt) and --damping-t >= 0")
        for who in ("pair", "wall", "plate"):
            FRICTION["friction.%s_mu" % who] = args.mu
            FRICTION["friction.%s_stiffness_ratio" % who] = args.kt_ratio
            FRICTION["friction.%s_damping_per_s" % who] = args.damping_t
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s]
        two = [int(s) for s in args.two_ranks.split(",") if s]
    except ValueError:
        die("--sizes and --two-ranks take whole numbers, e.g. --sizes 200,10000")
    if any(n < 40 for n in sizes):
        die("--sizes: N must be at least 40 (a box N/10 d0 wide)")
    fixed = []
    for given in (args.settings, args.settings_two_ranks):
        try:
            d = dict(kv.split("=", 1) for kv in given.split(",")) if given else {}
        except ValueError:
            die("--settings and --settings-two-ranks take KEY=VALUE,..., e.g. skin=0.4,every=10")
        unknown = set(d) - set(BASE) - {"bind"}
        if unknown:
            die("unknown setting(s) %s; known: %s" % (", ".join(sorted(unknown)), ", ".join(sorted(BASE) + ["bind"])))
        fixed.append(d)
    if not os.access(args.bin, os.X_OK):
        die("%s is missing: cargo build --release -p sim-node --example lammps_bed" % args.bin)
    lmp_path = shutil.which(args.lmp)
    if not lmp_path:
        die("LAMMPS (%s) is not installed: apt-get install -y lammps" % args.lmp)
    styles = subprocess.run([lmp_path, "-h"], capture_output=True, text=True).stdout
    if "gran/hooke" not in styles or "wall/gran" not in styles or (args.friction and "gran/hooke/history" not in styles):
        die("%s has no GRANULAR package (pair gran/hooke, fix wall/gran): install Debian's lammps" % lmp_path)
    mpirun = shutil.which("mpirun")
    if any(n in two for n in sizes) and not mpirun:
        die("mpirun is missing for two ranks: apt-get install -y openmpi-bin, or --two-ranks ''")
    global QUICK
    QUICK = args.quick
    work = args.work or tempfile.mkdtemp(prefix="lammps-harness-")
    os.makedirs(work, exist_ok=True)
    lmp = Lammps(lmp_path, mpirun, work)
    y, gamma = READINGS[args.reading]
    report = {"reading": args.reading, "Y": y, "gamma": gamma, "load_start": load(), "sizes": {},
              "friction": {"mu": args.mu, "kt_ratio": args.kt_ratio, "damping_t": args.damping_t,
                           "engine_keys": FRICTION} if args.friction else None}
    print("load average at the start: %s; %s; work files in %s" % (report["load_start"], lmp_path, work))
    report["restitution"] = restitution(args, args.bin, lmp, work)

    for n in sizes:
        data, ref = settle(args, args.bin, n, work)
        steps = window_steps(n)
        probe = ours(args.bin, "run", data=data, reading=args.reading, warmup=200, steps=steps, sample=SAMPLE)
        configs = [("engine", 1), ("lammps", 1)]
        if n in two:
            configs += [("engine", 2), ("lammps", 2)]
        best = {}
        sweeps = {}
        for ranks in sorted({r for w, r in configs if w == "lammps"}):
            given = fixed[0] if ranks == 1 else fixed[1]
            if given:
                best[ranks] = dict(best.get(1, BASE), **given)
            else:
                best[ranks], sweeps[ranks] = sweep(args, lmp, n, ranks, data, probe, best.get(1, BASE))
        variables = lammps_variables(args, data, steps)
        rounds = []
        for k in range(args.rounds if n <= 20000 else args.rounds_large):
            row = {"load": load()}
            for who, t in configs:
                label = "N=%d round %d %s %s" % (n, k + 1, who, "%d thread(s)" % t if who == "engine" else "%d rank(s)" % t)
                if who == "engine":
                    r = ours(args.bin, "run", data=data, reading=args.reading, warmup=200, steps=steps, sample=SAMPLE, threads=t)
                    check_state(r["ke_per_grain"], r["com_height_d0"], ref, args, label)
                    if r["rotates"] != args.friction:
                        fail("%s: the engine %s" % (label, "rotates without friction" if r["rotates"] else "does not rotate with friction"))
                    row[(who, t)] = r
                else:
                    r = lmp.go("in.bed", t, best[t], variables)
                    if check_lammps(r, n, probe, label):
                        spin = (r["end"].get("omega_abs_per_s"), row[("engine", t)]["omega_abs_per_s"]) if args.friction else (None, None)
                        if not args.friction and r["end"].get("omega_abs_per_s", 0) != 0:
                            fail("%s: LAMMPS's disks spin without friction" % label)
                        check_state(r["end"]["ke_per_grain"], r["end"]["com_height_d0"], ref, args, label, *spin)
                        r["ns_per_particle_step"] = ns_per_particle_step(r)
                        r["cpu_ns_per_particle_step"] = cpu_ns(r)
                    row[(who, t)] = r
            rounds.append(row)
        report["sizes"][n] = summarise(n, steps, ref, rounds, configs, best, sweeps)
        # Written after every size, so that a long run stopped later keeps what it measured.
        report["load_end"] = load()
        if args.json:
            with open(args.json, "w") as f:
                json.dump(report, f, indent=1, default=str)
    print("\nload average at the end: %s" % report["load_end"])
    if failures:
        print("\n%d check(s) failed:\n  %s" % (len(failures), "\n  ".join(failures)), file=sys.stderr)
        sys.exit(1)


def summarise(n, steps, ref, rounds, configs, best, sweeps):
    out = {"steps": steps, "reference": {k: ref.get(k) for k in ("ke_per_grain", "com_height_d0", "omega_abs_per_s", "written_at_step")},
           "best_settings": best, "sweeps": sweeps, "rounds": [], "table": {}}
    print("\nN=%d, %d timed steps per round (%d cycles), ns per particle-step:" % (n, steps, steps // STEPS_PER_CYCLE))
    for row in rounds:
        out["rounds"].append({"load": row["load"], **{"%s-%d" % k: v for k, v in row.items() if k != "load"}})
    for t in sorted({t for w, t in configs}):
        e = [row[("engine", t)] for row in rounds]
        l = [row[("lammps", t)] for row in rounds]
        ratios = [b["ns_per_particle_step"] / a["ns_per_particle_step"]
                  for a, b in zip(e, l) if "ns_per_particle_step" in b]
        ens = [a["ns_per_particle_step"] for a in e]
        lns = [b["ns_per_particle_step"] for b in l if "ns_per_particle_step" in b]
        if not lns:
            continue
        # The engine's CPU time comes from the kernel's per-thread run times, which advance
        # at scheduler ticks: a window of a few ms may read 0.
        cpu_ratios = [b["cpu_ns_per_particle_step"] / a["cpu_ns_per_particle_step"]
                      for a, b in zip(e, l) if "cpu_ns_per_particle_step" in b and a["cpu_ns_per_particle_step"] > 0]
        entry = {
            "engine_ns": st.median(ens), "engine_rounds": ens,
            "engine_cpu_ns": st.median(a["cpu_ns_per_particle_step"] for a in e),
            "lammps_ns": st.median(lns), "lammps_rounds": lns,
            "lammps_cpu_ns": st.median(b["cpu_ns_per_particle_step"] for b in l if "cpu_ns_per_particle_step" in b),
            "ratio_median": st.median(ratios), "ratios": ratios,
            "cpu_ratio_median": st.median(cpu_ratios) if cpu_ratios else None, "cpu_ratios": cpu_ratios,
            "engine_ke": st.median(a["ke_per_grain"] for a in e),
            "engine_com": st.median(a["com_height_d0"] for a in e),
            "lammps_ke": st.median(b["end"]["ke_per_grain"] for b in l if "end" in b),
            "lammps_com": st.median(b["end"]["com_height_d0"] for b in l if "end" in b),
            "engine_omega": st.median(a["omega_abs_per_s"] for a in e),
            "lammps_omega": st.median(b["end"].get("omega_abs_per_s", 0) for b in l if "end" in b),
            "engine_builds": e[0]["list_builds"], "engine_pairs_per_particle": e[0]["pairs_per_particle"],
            "lammps_builds": [b.get("builds") for b in l], "lammps_dangerous": [b.get("dangerous") for b in l],
            "lammps_neighs_per_atom": [b.get("neighs_per_atom") for b in l],
            "lammps_percent": l[-1].get("percent"), "lammps_cpu_percent": [b.get("cpu_percent") for b in l],
            "engine_command": e[0]["command"], "lammps_command": l[0]["command"],
        }
        out["table"]["%d" % t] = entry
        print("  engine %d thread(s) %7.2f  [%s]   LAMMPS %d rank(s) %7.2f  [%s]   ratio %.2f  [%s]"
              % (t, entry["engine_ns"], " ".join("%.2f" % x for x in ens), t, entry["lammps_ns"],
                 " ".join("%.2f" % x for x in lns), entry["ratio_median"], " ".join("%.2f" % x for x in ratios)))
        print("    CPU ns per particle-step: engine %.2f, LAMMPS %.2f, ratio %s (median of per-round ratios)"
              % (entry["engine_cpu_ns"], entry["lammps_cpu_ns"],
                 "%.2f" % entry["cpu_ratio_median"] if cpu_ratios else "-"))
        print("    steady state: kinetic energy per grain engine %.4g, LAMMPS %.4g, reference %.4g m0·m²/s²; "
              "centre of mass %.3f, %.3f, %.3f d0"
              % (entry["engine_ke"], entry["lammps_ke"], ref["ke_per_grain"], entry["engine_com"],
                 entry["lammps_com"], ref["com_height_d0"]))
        if entry["engine_omega"] or entry["lammps_omega"]:
            print("    mean |ω|: engine %.4g, LAMMPS %.4g rad/s (reference %.4g)"
                  % (entry["engine_omega"], entry["lammps_omega"], ref.get("omega_abs_per_s", 0)))
        print("    engine: %d list builds, %.3f listed pairs per particle; LAMMPS: builds %s, dangerous %s, "
              "neighbours/atom %s, %% of loop %s"
              % (entry["engine_builds"], entry["engine_pairs_per_particle"], entry["lammps_builds"],
                 entry["lammps_dangerous"], entry["lammps_neighs_per_atom"], entry["lammps_percent"]))
        print("    load per round: %s" % "; ".join(row["load"] for row in rounds))
        print("    $ %s\n    $ %s" % (entry["engine_command"], entry["lammps_command"]))
    return out


if __name__ == "__main__":
    main()
