"""Medians and ranges of a campaign.sh log: each code's time per
particle-step (shearband's per path) on 1 and 2 threads (ranks), the
speed-up within each round,
the best-of ratio (fastest 1-thread over fastest 2-thread time), the
1-thread ratio to LAMMPS round by round, the twins' ceiling, speed-up and
efficiency (examples/twin_timing.rs, from the sums of each round's
bursts), and the ping-pong times.

    python3 benches/two_vcpus/campaign_summary.py /tmp/campaign.log
"""

import collections
import re
import statistics
import sys


def read(path):
    rounds = []
    for line in open(path):
        if line.startswith("== round"):
            rounds.append(collections.defaultdict(list))
        elif rounds:
            m = re.match(
                r"(bench|lammps) N=(\d+) (?:threads|ranks)=(\d) .*?(?:isa=(\w+) .*)?"
                r"us_per_particle_step=([0-9.]+)",
                line,
            )
            if m:
                code = f"shearband {m[4]}" if m[1] == "bench" else m[1]
                rounds[-1][(code, int(m[2]), int(m[3]))].append(float(m[5]))
            m = re.match(
                r"twin_summary N=(\d+) isa=(\w+) sums: ceiling=([0-9.]+) "
                r"speedup=([0-9.]+) efficiency=([0-9.]+)",
                line,
            )
            if m:
                for k, what in enumerate(["ceiling", "speedup", "efficiency"]):
                    key = ("twins", m[2], int(m[1]), what)
                    rounds[-1][key].append(float(m[3 + k]))
            m = re.match(r"([0-9.]+) ns/roundtrip", line)
            if m:
                rounds[-1]["pingpong"].append(float(m[1]))
    return rounds


def show(name, xs):
    if xs:
        print(f"{name}: median {statistics.median(xs):.4g} "
              f"range {min(xs):.4g}-{max(xs):.4g} (n = {len(xs)})")


def main(path):
    rounds = read(path)
    codes = sorted({key[0] for r in rounds for key in r if key != "pingpong" and key[0] != "twins"})
    shearband = [c for c in codes if c != "lammps"]
    for code in codes:
        for n in [8000, 1000]:
            one = [t for r in rounds for t in r[(code, n, 1)]]
            two = [t for r in rounds for t in r[(code, n, 2)]]
            if not one or not two:
                continue
            show(f"{code} N={n} 1 thread (us)", one)
            show(f"{code} N={n} 2 threads (us)", two)
            speedup = [a / b for r in rounds for a, b in zip(r[(code, n, 1)], r[(code, n, 2)])]
            show(f"{code} N={n} speed-up", speedup)
            print(f"{code} N={n} best-of speed-up: {min(one) / min(two):.3f}")
    for code in shearband:
        for n in [8000, 1000]:
            ratio = [
                statistics.median(r[(code, n, 1)]) / statistics.median(r[("lammps", n, 1)])
                for r in rounds
                if r[(code, n, 1)] and r[("lammps", n, 1)]
            ]
            show(f"{code} / LAMMPS, 1 thread, N={n}, per round", ratio)
    twins = sorted({key[1:3] for r in rounds for key in r if key != "pingpong" and key[0] == "twins"})
    for isa, n in twins:
        for what in ["ceiling", "speedup", "efficiency"]:
            xs = [x for r in rounds for x in r[("twins", isa, n, what)]]
            show(f"twins {isa} N={n} {what}, per round", xs)
    show("ping-pong (ns)", [t for r in rounds for t in r["pingpong"]])


if __name__ == "__main__":
    main(sys.argv[1])
