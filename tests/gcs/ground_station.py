#!/usr/bin/env python3
"""A pymavlink ground station against a live `runtime launch` (tests/mavlink.rs).

It binds udpin:127.0.0.1:14550 as ground stations do, and checks what
issue 32 asks of the endpoint, in order. It prints one JSON object of what
it measured on stdout, and exits 1 naming the first check that failed.
Usage: ground_station.py Z_NEW KEYHEX RUN_DIR
"""
import json
import os
import signal
import socket
import sys
import time

from pymavlink import mavutil

Z_NEW = float(sys.argv[1])
KEY = bytes.fromhex(sys.argv[2])
RUN = os.path.realpath(sys.argv[3])
report = {}
T0 = time.monotonic()


def fail(why):
    report["failed"] = why
    print(json.dumps(report))
    sys.exit(1)


m = mavutil.mavlink_connection("udpin:127.0.0.1:14550", source_system=255, source_component=190)
hb = m.wait_heartbeat(timeout=30)
if hb is None:
    fail("no HEARTBEAT within 30 s")
sysid, compid = m.target_system, m.target_component
report["heartbeat"] = {"type": hb.type, "autopilot": hb.autopilot, "base_mode": hb.base_mode, "custom_mode": hb.custom_mode}
if hb.type != 2 or hb.autopilot != 0 or not hb.base_mode & 1:
    fail(f"HEARTBEAT type {hb.type} autopilot {hb.autopilot} base_mode {hb.base_mode}")
texts = []


def pump(seconds, want=None):
    """Reads for `seconds`; returns the messages of types `want`."""
    got = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        msg = m.recv_match(blocking=True, timeout=0.05)
        if msg is None:
            continue
        t = msg.get_type()
        if t == "STATUSTEXT":
            texts.append(msg.text)
        if want is None or t in want:
            got.append((time.monotonic(), msg))
    return got


def command(cmd, *params, wait=1.0, tries=3):
    """COMMAND_LONG, sent again up to `tries` times as ground stations do."""
    for i in range(tries):
        r = command_once(cmd, params, i, wait)
        if r is not None:
            return r
    return None


def command_once(cmd, params, confirmation, wait):
    p = list(params) + [0] * (7 - len(params))
    m.mav.command_long_send(sysid, compid, cmd, confirmation, *p)
    end = time.monotonic() + wait
    while time.monotonic() < end:
        a = m.recv_match(blocking=True, timeout=0.05)
        if a is None:
            continue
        if a.get_type() == "STATUSTEXT":
            texts.append(a.text)
        if a.get_type() == "COMMAND_ACK" and a.command == cmd:
            return a.result
    return None


def need_ack(name, cmd, want, *params):
    r = command(cmd, *params)
    report[name] = r
    if r != want:
        fail(f"{name}: COMMAND_ACK {r}, wanted {want}")


# the vehicle has a key: unsigned commands get no answer, signed ones do
report["unsigned_ack"] = command(511, 141, 200000, wait=1.5, tries=1)
if report["unsigned_ack"] is not None:
    fail(f"an unsigned command was answered: {report['unsigned_ack']}")
m.setup_signing(KEY, sign_outgoing=True)

# 511 on ALTITUDE at 5 Hz, then HEARTBEAT and ALTITUDE counted over 5 s
need_ack("interval_ack", 511, 0, 141, 200000)
got = pump(5.0, {"HEARTBEAT", "ALTITUDE"})


def rate(kind):
    """Messages per second between the first and the last of 5 s."""
    ts = [t for t, g in got if g.get_type() == kind]
    return (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 2 else 0.0


hz = {k: rate(k) for k in ("HEARTBEAT", "ALTITUDE")}
report["rates_hz"] = hz
if not 0.9 <= hz["HEARTBEAT"] <= 1.1 or not 4.5 <= hz["ALTITUDE"] <= 5.5:
    fail(f"rates {hz}: HEARTBEAT 1 Hz and ALTITUDE 5 Hz within 10 %")

# AUTOPILOT_VERSION by 512, MISSION_COUNT 0
need_ack("request_ack", 512, 0, 148)
m.mav.mission_request_list_send(sysid, compid)
mc = m.recv_match(type="MISSION_COUNT", blocking=True, timeout=3)
report["mission_count"] = None if mc is None else mc.count
if mc is None or mc.count != 0:
    fail("no MISSION_COUNT 0")

# setpoints at 5 Hz until the height has held within 2 cm for 1 s (at
# most 10 s), then none
Z_IGNORE_NOT = 0b0000_1111_1111_1011  # every field ignored but z
last_alt, near_since = None, None
t0 = time.monotonic()
while time.monotonic() - t0 < 10.0:
    m.mav.set_position_target_local_ned_send(0, sysid, compid, 1, Z_IGNORE_NOT, 0, 0, -Z_NEW, 0, 0, 0, 0, 0, 0, 0, 0)
    for t, a in pump(0.2, {"ALTITUDE"}):
        last_alt = a
        near = abs(a.altitude_local - Z_NEW) <= 0.02
        near_since = (near_since or t) if near else None
    if near_since is not None and time.monotonic() - near_since >= 1.0:
        break
if last_alt is None:
    fail("no ALTITUDE while streaming setpoints")
report["setpoints_s"] = round(time.monotonic() - t0, 2)
report["altitude_after_setpoints"] = last_alt.altitude_local
if abs(last_alt.altitude_local - Z_NEW) > 0.02:
    fail(f"altitude_local {last_alt.altitude_local} not within 2 cm of {Z_NEW} after 10 s")
pump(1.5)
report["held"] = any("setpoints stopped" in t for t in texts)
if not report["held"]:
    fail(f"no STATUSTEXT that the setpoints stopped: {texts}")

# 420 denied while SYS_FAILURE_EN is 0
need_ack("inject_denied", 420, 2, 7, 4, 0)  # MAV_RESULT_DENIED
m.mav.param_set_send(sysid, compid, b"SYS_FAILURE_EN", 1.0, 9)
pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
report["sys_failure_en"] = None if pv is None else pv.param_value
if pv is None or pv.param_value != 1.0:
    fail("SYS_FAILURE_EN not set to 1")



def mavlink_pid():
    """The `mavlink` service of this run, from /proc."""
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            argv = open(f"/proc/{p}/cmdline", "rb").read().split(b"\0")
        except OSError:
            continue
        if argv and argv[0].endswith(b"/mavlink") and RUN.encode() in b" ".join(argv):
            return int(p)
    return None


# SIGKILL the endpoint: it restarts with its parameters and intervals
pid = mavlink_pid()
if pid is None:
    fail("no mavlink process of this run")
os.kill(pid, signal.SIGKILL)
time.sleep(0.3)
hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=10)
report["restarted"] = mavlink_pid() not in (None, pid) and hb is not None
if not report["restarted"]:
    fail("the endpoint did not come back after SIGKILL")
m.mav.param_request_read_send(sysid, compid, b"SYS_FAILURE_EN", -1)
pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=3)
report["sys_failure_en_after_restart"] = None if pv is None else pv.param_value
if pv is None or pv.param_value != 1.0:
    fail("SYS_FAILURE_EN lost in the restart")
got = pump(2.5, {"ALTITUDE"})
report["altitude_hz_after_restart"] = rate("ALTITUDE")
if not 4.5 <= report["altitude_hz_after_restart"] <= 5.5:
    fail(f"ALTITUDE's interval lost in the restart: {report['altitude_hz_after_restart']} Hz")

# 10 000 garbage datagrams a second for 2 s on the endpoint's port, from
# another socket: the telemetry keeps coming here
flood = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
flood.setblocking(False)
sent, t0, beats = 0, time.monotonic(), 0
while time.monotonic() - t0 < 2.0:
    for _ in range(100):
        try:
            flood.sendto(os.urandom(40), ("127.0.0.1", 14580))
            sent += 1
        except BlockingIOError:
            pass
    while True:
        msg = m.recv_match(blocking=False)
        if msg is None:
            break
        beats += msg.get_type() == "HEARTBEAT"
    while time.monotonic() - t0 < sent / 10000.0:
        time.sleep(0.001)
report["flood"] = {"sent": sent, "heartbeats_meanwhile": beats}
if sent < 19000 or beats < 1:
    fail(f"flood: {report['flood']}")

# DISTANCE_SENSOR WRONG: ACK, alarm, health bit dropped, STATUSTEXT; OK clears
n0 = len(texts)
need_ack("inject_wrong", 420, 0, 7, 4, 0)
seen = {"alarm": False, "unhealthy": False, "injected_text": False}
t0 = time.monotonic()
while not all(seen.values()) and time.monotonic() - t0 < 5.0:
    for _, s in pump(0.25, {"SYS_STATUS"}):
        if not s.onboard_control_sensors_health & 0x08:
            seen["unhealthy"] = True
    seen["alarm"] = any(t.startswith("alarm:") for t in texts[n0:])
    seen["injected_text"] = any("injected fault: altimeter WRONG" in t for t in texts[n0:])
report["wrong"] = seen
if not all(seen.values()):
    fail(f"WRONG: {seen}, texts {texts}")
n0 = len(texts)
need_ack("inject_ok", 420, 0, 7, 0, 0)
t0 = time.monotonic()
while "alarm cleared" not in texts[n0:] and time.monotonic() - t0 < 4.0:
    pump(0.25)
report["cleared"] = "alarm cleared" in texts[n0:]
if not report["cleared"]:
    fail(f"no alarm cleared after OK: {texts}")

# 176: FTC2 in the heartbeat's custom mode
need_ack("mode_ack", 176, 0, 1, 2)
hb = m.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
report["custom_mode"] = None if hb is None else hb.custom_mode
if hb is None or hb.custom_mode & 0xFF != 2:
    fail("the heartbeat's law is not FTC2 after DO_SET_MODE")
need_ack("unsupported", 400, 3)
report["texts"] = texts
report["session_s"] = round(time.monotonic() - T0, 2)
print(json.dumps(report))
