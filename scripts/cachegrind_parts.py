#!/usr/bin/env python3
"""Instructions per flight-tick of a lockstep campaign, by part, counted by
cachegrind (exact, whatever the host's noise): the table issue 35 works from.

    python3 scripts/cachegrind_parts.py [--seeds 48] [--scenario paper-sim] [--runtime PATH] [--json]

It runs `runtime sim --scenario S --controller all --seeds 0..N --json`
under `valgrind --tool=cachegrind --cache-sim=no`, sums each function's
own instructions (inlined code counts where it was inlined, under its
source file), and groups them by the part of the flight they belong to,
matching each "file:function". A flight-tick is
one tick of one flight: seeds × 3 laws × (duration / tick + 1).
"""

import argparse
import collections
import json
import os
import re
import subprocess
import sys
import tempfile
import tomllib

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.join(HERE, "..")

# (part, pattern on "file:function"), first match wins
PARTS = [
    ("plant kernel (soa_*)", r"plant::soa_"),
    ("plant batch plumbing (step_many, step_batch)", r"Plant::step_many|Node for hoverguard_services::plant::Plant>::step_batch"),
    ("SLAM capture queue (Slam::capture)", r"Slam::capture"),
    ("SLAM step", r"SlamNode"),
    ("sensors (SensorsNode::step)", r"SensorsNode"),
    # the laws' steps are inlined into the batch's loop: their code by its file
    ("laws and detector (inner, outer, detector)", r"InnerNode|OuterNode|Detector|OuterLaw|InnerPi|/ftc_control\.rs:|/fault_detection\.rs:|/nodes/(inner|outer|detector)\.rs:"),
    ("recorder and scoring (Recorder::run)", r"sim::Recorder"),
    ("dispatch (NodeBatch::run)", r"NodeBatch"),
    ("Lockstep::run_inner", r"Lockstep::run_inner"),
    ("fault models (step_faults)", r"FaultModel::step_faults"),
]


def flight_ticks(scenario, seeds):
    path = os.path.join(REPO, "services", "scenarios", f"{scenario}.toml")
    with open(path, "rb") as f:
        s = tomllib.load(f)
    ticks = round(s["duration_s"] * 1e9 / s["tick_ns"]) + 1
    return seeds * 3 * ticks


def count(runtime, scenario, seeds):
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "cg.out")
        cmd = ["valgrind", "--tool=cachegrind", "--cache-sim=no", f"--cachegrind-out-file={out}"]
        cmd += [runtime, "sim", "--scenario", scenario, "--controller", "all", "--seeds", f"0..{seeds}", "--json"]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        text = subprocess.run(
            ["cg_annotate", "--threshold=0", "--auto=no", out], check=True, capture_output=True, text=True
        ).stdout
    total, by_fn = None, collections.Counter()
    for line in text.splitlines():
        m = re.match(r"\s*([\d,]+)\s+(?:\([^)]*\)\s+)?(.*)$", line)
        if not m:
            continue
        n, what = int(m.group(1).replace(",", "")), m.group(2).strip()
        if what == "PROGRAM TOTALS":
            total = n
        elif ":" in what:
            by_fn[what] += n
    return total, by_fn


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=48)
    p.add_argument("--scenario", default="paper-sim")
    p.add_argument("--runtime", default=os.path.join(REPO, "target", "release", "runtime"))
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    if not os.access(a.runtime, os.X_OK):
        print(f"cachegrind_parts: --runtime {a.runtime}: not an executable", file=sys.stderr)
        return 2
    total, by_fn = count(a.runtime, a.scenario, a.seeds)
    ft = flight_ticks(a.scenario, a.seeds)
    parts = collections.Counter()
    for fn, n in by_fn.items():
        part = next((name for name, pat in PARTS if re.search(pat, fn)), "the rest (start-up, parsing, output)")
        parts[part] += n
    rows = [(name, parts[name]) for name, _ in PARTS] + [("the rest (start-up, parsing, output)", parts["the rest (start-up, parsing, output)"])]
    result = {
        "command": f"runtime sim --scenario {a.scenario} --controller all --seeds 0..{a.seeds} --json",
        "instructions": total,
        "flight_ticks": ft,
        "per_flight_tick": round(total / ft, 1),
        "parts": {name: {"instructions": n, "per_flight_tick": round(n / ft, 1)} for name, n in rows},
    }
    if a.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{result['command']}: {total:,} instructions, {ft:,} flight-ticks, {total / ft:.0f} a flight-tick\n")
    print("| part | instructions per flight-tick |\n|---|---:|")
    for name, n in rows:
        print(f"| {name} | {n / ft:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
