#!/usr/bin/env python3
"""The endurance verdict of a `viwo soak` run (issue bounds), from its soak.csv.

    python3 scripts/soak_verdict.py OUT_DIR/soak.csv

Per row (a minute): SLAM error mean <= 0.05 m and max <= 0.15 m, fused mean <= 0.10 m,
visual poses >= 15 Hz, >= 99 % of processed frames tracked, no visual pose refused as
too old; the RSS at the end <= 1.1 x the RSS at 10 min; the log <= 8 MB/s. Prints each
check and exits 1 if one fails. (Loops in every lap: `viwo soak` prints the longest time
without an accepted loop at its end; shorter than a lap means every lap closed one.)
"""
import csv
import sys


def main():
    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    rows = list(csv.DictReader(open(args[0])))
    f = lambda r, k: float(r[k])
    checks = []

    def check(name, ok, detail):
        checks.append(ok)
        print(f"{'ok  ' if ok else 'FAIL'} {name}: {detail}")

    worst = lambda k: max(f(r, k) for r in rows)
    check("SLAM error mean <= 0.05 m", worst("slam_err_mean_m") <= 0.05, f"worst {worst('slam_err_mean_m'):.4f}")
    check("SLAM error max <= 0.15 m", worst("slam_err_max_m") <= 0.15, f"worst {worst('slam_err_max_m'):.4f}")
    check("fused error mean <= 0.10 m", worst("fused_err_mean_m") <= 0.10, f"worst {worst('fused_err_mean_m'):.4f}")
    hz = min(f(r, "visual_hz") for r in rows)
    check("visual poses >= 15 Hz", hz >= 15.0, f"lowest {hz:.1f}")
    tr = min(f(r, "tracked") / max(f(r, "processed"), 1.0) for r in rows)
    check(">= 99 % tracked", tr >= 0.99, f"lowest {100 * tr:.2f} %")
    old = sum(int(r["visual_too_old"]) for r in rows)
    check("no visual pose too old", old == 0, f"{old} in all")
    at = lambda t: min(rows, key=lambda r: abs(f(r, "t1_s") - t))
    r10, rend = at(600.0), rows[-1]
    ratio = f(rend, "rss_mib") / f(r10, "rss_mib")
    check(
        "RSS at the end <= 1.1 x RSS at 10 min",
        ratio <= 1.1,
        f"{f(r10, 'rss_mib'):.1f} MiB at {f(r10, 't1_s'):.0f} s -> {f(rend, 'rss_mib'):.1f} MiB at {f(rend, 't1_s'):.0f} s ({ratio:.3f} x)",
    )
    span = f(rows[-1], "t1_s") - f(rows[0], "t0_s")
    if any(f(r, "log_mb") > 0 for r in rows):
        # Per row: the directory's growth over the row (a row that deleted old files
        # shrinks it and says nothing of the rate).
        prev, rates = 0.0, []
        for r in rows:
            dt = f(r, "t1_s") - f(r, "t0_s")
            if dt > 0 and f(r, "log_mb") >= prev:
                rates.append((f(r, "log_mb") - prev) / dt)
            prev = f(r, "log_mb")
        check("log <= 8 MB/s", max(rates) <= 8.0, f"at most {max(rates):.2f} MB/s in a row")
    sys.exit(0 if all(checks) else 1)


main()
