#!/usr/bin/env python3
"""Markdown table of compare_fmm3d.sh output (JSON lines): ours against FMM3D, same run.

  side_by_side_table.py RUNS.jsonl [--chart OUT.jsonl]

One row per (points, kernel, N, digits); the ratio is our evaluate seconds over FMM3D's.
--chart writes the N = 1e5 Stokeslet rows in the input format of `--example chart`.
"""
import json, sys

rows = [json.loads(l) for l in open(sys.argv[1]) if l.startswith("{")]
key = lambda r: (r["points"], r.get("kernel", "stokeslet"), r["n"], r["digits"])
ours = {key(r): r for r in rows if r["who"] == "leuko-fmm"}
peer = {key(r): r for r in rows if r["who"].startswith("fmm3d")}
direct = {key(r)[:3]: r for r in rows if r["who"] == "direct"}
print("| points | kernel | N | digits | ours evaluate (s) | ours error | ours setup (s) | ours peak RSS (MB) "
      "| FMM3D evaluate (s) | FMM3D error | ours / FMM3D | direct (s) |")
print("|---|---|---|---|---|---|---|---|---|---|---|---|")
for k in sorted(ours, key=lambda k: (k[0], k[1], k[2], k[3])):
    o, p, d = ours[k], peer.get(k), direct.get(k[:3])
    pe = f"{p['evaluate_seconds']:.2f} | {p['rel_err']:.1e} | {o['evaluate_seconds'] / p['evaluate_seconds']:.2f}x" if p else "- | - | -"
    de = f"{d['evaluate_seconds']:.2f}" if d else "-"
    print(f"| {k[0]} | {k[1]} | {k[2]:.0e} | {k[3]} | {o['evaluate_seconds']:.2f} | {o['rel_err']:.1e} "
          f"| {o['setup_seconds']:.2f} | {o['peak_rss_mb']:.0f} | {pe} | {de} |")
if len(sys.argv) > 3 and sys.argv[2] == "--chart":
    with open(sys.argv[3], "w") as f:
        for r in rows:
            if r["n"] in (100000, 100224) and r.get("kernel", "stokeslet") == "stokeslet":
                f.write(json.dumps({k: r[k] for k in ("who", "points", "n", "digits", "evaluate_seconds", "rel_err")}) + "\n")
