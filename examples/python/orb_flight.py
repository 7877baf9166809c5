"""Flies `runtime launch` with OpenCV's odometry (`orb_odometry.py`) as its
vision, an `external` source closed on a library nobody here wrote, and
reports y_v's accuracy at capture and at use as docs/vision.md defines them.
With --compare, the same launch with the `emulated` and `tracked` sources
too, one after the other, for the table of docs/nodes.md.

    python orb_flight.py --out DIR [--duration 30] [--compare] [--set KEY=VALUE ...]

- at capture: the ATE (`runtime trajectory --align none`) of y_v at each new
  tracked frame's capture time against the truth z of every tick;
- at use: the RMSE of the trace's y_v − z from `metric.rmse_from_s` on
  (latency and frame hold included).
"""

import argparse
import csv
import json
import os
import socket
import subprocess
import sys
import threading
import time
import tomllib

import orb_odometry

HERE = os.path.dirname(os.path.abspath(__file__))
RUNTIME = os.path.join(HERE, "..", "..", "target", "release", "runtime")


def free_port():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def listed(runtime, out, seconds=20.0):
    """The flight writing to `out` as `runtime ps --json` lists it."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ps = json.loads(subprocess.run([runtime, "ps", "--json"], capture_output=True, check=True).stdout)
        for f in ps:
            if f.get("out") == out and f.get("iceoryx2_config"):
                return f
        time.sleep(0.05)
    raise TimeoutError(f"no flight writing {out} in `runtime ps` after {seconds} s")


def launch(a, source, out, sets):
    cmd = [a.runtime, "launch", "--scenario", a.scenario, "--controller", a.controller]
    cmd += ["--seed", str(a.seed), "--duration", str(a.duration), "--out", out, "--json", "--no-mcap"]
    for kv in [f"slam.source={source}"] + sets + a.set:
        cmd += ["--set", kv]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def fly_external(a, out):
    port = free_port()
    sets = [
        "slam.external_frames=true",
        f"slam.external_listen=127.0.0.1:{port}",
        f"slam.replay_height_m={a.replay_height_m}",
    ]
    p = launch(a, "external", out, sets)
    # the launcher's pipes are drained beside the odometry: a full pipe would stall it
    done = {}
    reader = threading.Thread(target=lambda: done.update(zip(("stdout", "stderr"), p.communicate())))
    reader.start()
    f = listed(a.runtime, out)
    vo_args = argparse.Namespace(
        run=f["run"],
        config=f["iceoryx2_config"],
        scenario=os.path.join(out, "scenario.toml"),
        poses=os.path.join(out, "orb_poses.tum"),
        features=orb_odometry.Settings().features,
        seconds=a.duration + 30.0,
        open_seconds=20.0,
    )
    vo = orb_odometry.run(vo_args)
    reader.join()
    return p.returncode, done.get("stderr", ""), vo


def fly_plain(a, source, out):
    p = launch(a, source, out, [])
    _, err = p.communicate()
    return p.returncode, err, None


def accuracy(runtime, out):
    with open(os.path.join(out, "scenario.toml"), "rb") as f:
        s = tomllib.load(f)
    with open(os.path.join(out, "trace.csv")) as f:
        rows = list(csv.DictReader(f))
    # the launch writes both, as `runtime sim --out` does
    paths = {name: os.path.join(out, name) for name in ("vision.tum", "groundtruth.tum")}
    with open(paths["vision.tum"]) as f:
        frames = sum(1 for line in f if line.strip() and not line.startswith("#"))
    ate = json.loads(
        subprocess.run(
            [runtime, "trajectory", "--reference", paths["groundtruth.tum"], "--estimate", paths["vision.tum"], "--json"],
            capture_output=True,
            check=True,
        ).stdout
    )
    from_s = s["metric"]["rmse_from_s"]
    use = [(float(r["y_v"]) - float(r["z"])) ** 2 for r in rows if float(r["t"]) >= from_s]
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    return {
        "at_capture_mm": round(1e3 * ate["ate_m"]["stats"]["rmse"], 3),
        "at_use_mm": round(1e3 * (sum(use) / len(use)) ** 0.5, 3),
        "tracked_frames": frames,
        "rows": len(rows),
        "misses": summary.get("misses"),
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="a folder for the flights (one per source)")
    p.add_argument("--runtime", default=RUNTIME)
    p.add_argument("--scenario", default="bebop-hover")
    p.add_argument("--controller", default="ftc1")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--replay-height-m", type=float, default=1.0, help="slam.replay_height_m of the flight")
    p.add_argument("--compare", action="store_true", help="fly emulated and tracked too")
    p.add_argument("--set", action="append", default=[], help="KEY=VALUE for every flight")
    a = p.parse_args()
    if not os.access(a.runtime, os.X_OK):
        print(f"orb_flight: --runtime {a.runtime}: not an executable (cargo build --release)", file=sys.stderr)
        return 2
    os.makedirs(a.out, exist_ok=True)
    result, worst = {}, 0
    for source in ["external"] + (["emulated", "tracked"] if a.compare else []):
        out = os.path.abspath(os.path.join(a.out, source))
        if source == "external":
            code, err, vo = fly_external(a, out)
        else:
            code, err, vo = fly_plain(a, source, out)
        if code != 0:
            print(f"orb_flight: the {source} launch exited {code}:\n{err}", file=sys.stderr)
            worst = code or 1
            continue
        result[source] = {**accuracy(a.runtime, out), **({"orb": vo} if vo else {})}
        print(json.dumps({source: result[source]}), file=sys.stderr)
    print(json.dumps(result, indent=2))
    return worst


if __name__ == "__main__":
    sys.exit(main())
