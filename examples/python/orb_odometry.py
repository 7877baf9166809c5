"""An outside visual odometry in a live flight: OpenCV's ORB (`orb_vo.py`)
on the camera's frames and eq. 12's depth, read in place from shared memory
(`bulk/frame`, `bulk/depth`, with iceoryx2's own Python package), its poses
sent back as TUM lines through the `external` source's UDP protocol
(docs/vision.md). The flight must run `slam.source = "external"` with
`slam.external_frames = true`.

    python orb_odometry.py --run RUN --config ROOT/RUN/config/iceoryx2.toml \
        --scenario OUT/scenario.toml [--poses sent.tum] [--seconds S]

It reads the camera, the tick, `slam.replay_height_m` and
`slam.external_listen` from the flight's own `scenario.toml`. It stops when
frames stop coming for two seconds (the flight ended) or after S seconds,
and prints a JSON summary.
"""

import argparse
import json
import os
import socket
import sys
import time
import tomllib

import cv2
import numpy as np

import flight_client
from flight_client import hg
from orb_vo import OrbOdometry, Settings, intrinsics

# frames held before the first depth image of one of them comes
HELD_BEFORE_MAP = 8
# no frame for this long after frames came: the flight ended
QUIET_S = 2.0
# a frame captured this close to the flight's end is its last one
LAST_FRAME_S = 0.1


class Flight:
    """What the odometry needs of the flight's scenario."""

    def __init__(self, path):
        with open(path, "rb") as f:
            s = tomllib.load(f)

        def need(key):
            v = s
            for k in key.split("."):
                if not isinstance(v, dict) or k not in v:
                    raise ValueError(f"no field `{key}` (the flight's own OUT/scenario.toml has every field)")
                v = v[k]
            return v

        if need("slam.source") != "external" or not need("slam.external_frames"):
            raise ValueError("slam.source must be `external` with slam.external_frames = true")
        self.K = intrinsics(*(need(f"slam.camera.{k}") for k in ("fx", "fy", "cx", "cy")))
        self.tick_s = need("tick_ns") / 1e9
        self.duration_s = need("duration_s")
        self.height_m = need("slam.replay_height_m")
        host, port = need("slam.external_listen").rsplit(":", 1)
        self.listen = (host, int(port))


def sound(v):
    """The header as every hoverguard consumer checks it."""
    return v.header.schema_version == hg.SCHEMA_VERSION and hg.checksum(v) == v.header.checksum


def pixels(array, w, h):
    """A sample's image as a numpy view into shared memory (no copy)."""
    return np.ctypeslib.as_array(array)[: w * h].reshape(h, w)


class Node:
    """The odometry between the streams and the UDP socket."""

    def __init__(self, flight, settings, poses):
        self.f = flight
        self.vo = OrbOdometry(flight.K, settings)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.poses = poses
        self.held = {}
        # C0 → the camera of a level vehicle at slam.replay_height_m
        self.shift = None
        self.last_line = None
        self.newest_s = 0.0
        self.n = {"frames": 0, "ok": 0, "lost": 0, "unusable": 0, "refused": 0}
        self.step_ms = []
        self.age_ms = []

    def send(self, t, pose, state):
        if pose is not None:
            self.last_line = self.vo.tum_line(t, pose, self.shift)
        elif self.last_line is None:
            return
        else:
            # a lost frame: the last pose, at this frame's time, marked lost
            self.last_line = f"{t:.6f} " + self.last_line.split(" ", 1)[1]
        line = f"{self.last_line} {state}\n"
        self.sock.sendto(line.encode(), self.f.listen)
        if self.poses:
            self.poses.write(line)

    def frame(self, fr):
        self.n["frames"] += 1
        t = fr.capture_tick * self.f.tick_s
        self.newest_s = t
        if not self.vo.initialised:
            self.held[fr.frame] = (t, pixels(fr.pixels, fr.width, fr.height).copy())
            for old in sorted(self.held)[:-HELD_BEFORE_MAP]:
                del self.held[old]
            return
        if fr.unusable:
            self.n["unusable"] += 1
            self.send(t, None, "lost")
            return
        t0 = time.perf_counter()
        pose = self.vo.track(pixels(fr.pixels, fr.width, fr.height))
        self.step_ms.append(1e3 * (time.perf_counter() - t0))
        self.n["ok" if pose is not None else "lost"] += 1
        self.send(t, pose, "ok" if pose is not None else "lost")
        self.age_ms.append((time.clock_gettime_ns(time.CLOCK_MONOTONIC) - fr.header.publish_ns) / 1e6)

    def depth(self, d):
        if self.vo.initialised or not d.valid or d.frame not in self.held:
            return
        t, gray = self.held[d.frame]
        if self.vo.initialise(gray, pixels(d.depth, d.width, d.height)):
            # C0's centre sits (h₀ − h_rep) along the ground's normal above
            # that camera's, with the same axes (the vehicle is level)
            n, _ = self.vo.plane
            self.shift = (d.height_m - self.f.height_m) * n
            self.held.clear()
            self.n["ok"] += 1
            self.send(t, self.vo.pose, "ok")

    def summary(self):
        q = lambda xs, p: round(float(np.percentile(xs, p)), 2) if xs else None
        return {
            **self.n,
            "keyframes": self.vo.keyframes,
            "track_ms_p50": q(self.step_ms, 50),
            "track_ms_p99": q(self.step_ms, 99),
            "age_at_send_ms_p50": q(self.age_ms, 50),
            "age_at_send_ms_p99": q(self.age_ms, 99),
        }


def run(a):
    # one thread: the flight's loops hold the CPUs, and ORB on one thread
    # was no slower here (11.6 against 14.5 ms a frame, offline)
    cv2.setNumThreads(1)
    flight = Flight(a.scenario)
    node, streams = flight_client.open_flight(a.config, a.run, ("bulk/frame", "bulk/depth"), a.open_seconds)
    poses = open(a.poses, "w") if a.poses else None
    me = Node(flight, Settings(features=a.features), poses)
    end, last = time.monotonic() + a.seconds, None
    while time.monotonic() < end:
        got = False
        for name, (sample_type, sub) in streams.items():
            while (s := sub.receive()) is not None:
                got = True
                v = s.payload().contents
                if not sound(v):
                    me.n["refused"] += 1
                elif name == "bulk/frame":
                    me.frame(v)
                else:
                    me.depth(v)
                # the views into it end here: the chunk goes back
                del v
                s.delete()
        now = time.monotonic()
        if me.newest_s >= me.f.duration_s - LAST_FRAME_S:
            break  # leave before the launcher removes the flight's services
        if got:
            last = now
        elif last is not None and now - last > QUIET_S:
            break
        else:
            time.sleep(0.002)
    if poses:
        poses.close()
    # the subscribers and the node go before the flight's services do
    del streams, node
    return me.summary()


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, help="the flight's run id (`runtime ps`)")
    p.add_argument("--config", required=True, help="the run's config/iceoryx2.toml")
    p.add_argument("--scenario", required=True, help="the flight's OUT/scenario.toml")
    p.add_argument("--poses", help="also write every line sent here")
    p.add_argument("--features", type=int, default=Settings().features)
    p.add_argument("--seconds", type=float, default=600.0, help="stop after this long at most")
    p.add_argument("--open-seconds", type=float, default=20.0, help="wait this long for the streams")
    a = p.parse_args()
    for flag, path in (("--config", a.config), ("--scenario", a.scenario)):
        if not os.path.isfile(path):
            print(f"orb_odometry: {flag} {path}: no such file", file=sys.stderr)
            return 2
    try:
        summary = run(a)
    except (ValueError, KeyError, tomllib.TOMLDecodeError) as e:
        print(f"orb_odometry: --scenario {a.scenario}: {e}", file=sys.stderr)
        return 2
    except TimeoutError as e:
        print(f"orb_odometry: {e}", file=sys.stderr)
        return 1
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
