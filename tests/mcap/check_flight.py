"""A flight's MCAP read by the registry's `mcap` reader (pinned in
scripts/requirements-mcap.txt), held against the flight's own files.

    check_flight.py FLIGHT.mcap --trace trace.csv --expect COUNTS.json
        [--events events.jsonl] [--scenario NAME] [--repair-from CUT.mcap]

--expect: the messages each stream must have (a launch's: what its monitor
received, summary.json's `received`). /imu is in no trace column: its y_i
is held against the shared altimeter samples of its ticks. --repair-from: FLIGHT.mcap is first
written from CUT.mcap, a file cut by a crash, as `mcap recover` does: every
record read in order until the cut, into a new, indexed file; then the
repaired file is checked as a prefix of the flight (at most the counts,
each sample its trace row's). Prints what it checked as JSON; exits 1
naming the first mismatch.
"""

import argparse
import csv
import json
import math
import sys
import tomllib

from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import Writer

# trace.csv's columns, by the stream and the field of the sample behind them
COLUMNS = {
    "truth": {"z": "z", "v": "v"},
    "altimeter": {
        "y_r": ("shared", 0),
        "dy_r": ("shared", 1),
        "y_i": ("shared", 2),
        "delta": "delta",
    },
    "pose": {"y_v": "y_v", "capture_tick": "capture_tick", "tracking": "tracking"},
    "fault_status": {"r1": "r1", "r2": "r2", "j_eval": "j_eval", "fault": "fault"},
    "v_ref": {"z_ref": "z_ref", "mode": "mode", "v_ref": "v_ref"},
    "thrust": {"u_v": "u_v"},
}
INTEGERS = {"capture_tick", "tracking", "fault", "mode"}


def fail(why):
    print(f"check_flight: {why}", file=sys.stderr)
    sys.exit(1)


def repair(cut, out):
    """What `mcap recover` does: records in order until the cut."""
    schemas, channels, n = {}, {}, 0
    with open(cut, "rb") as f, open(out, "wb") as o:
        w = Writer(o)
        w.start(profile="", library="check_flight.py (repair)")
        try:
            for r in StreamReader(f, skip_magic=False).records:
                if isinstance(r, Schema) and r.id not in schemas:
                    schemas[r.id] = w.register_schema(r.name, r.encoding, r.data)
                elif isinstance(r, Channel) and r.id not in channels:
                    channels[r.id] = w.register_channel(
                        r.topic, r.message_encoding, schemas.get(r.schema_id, 0), r.metadata
                    )
                elif isinstance(r, Metadata):
                    w.add_metadata(r.name, r.metadata)
                elif isinstance(r, Message):
                    w.add_message(channels[r.channel_id], r.log_time, r.data, r.publish_time, r.sequence)
                    n += 1
        except Exception as e:  # the cut: whatever the reader raises there
            cut_by = type(e).__name__
        else:
            cut_by = None
        w.finish()
    return n, cut_by


def trace_rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def same(csv_text, value, integer):
    if integer:
        return value is not None and int(csv_text) == value
    x = float(csv_text)
    if value is None:  # JSON has no NaN: a non-finite value is null
        return not math.isfinite(x)
    return x == value


def field(msg, f):
    return msg[f[0]][f[1]] if isinstance(f, tuple) else msg[f]


def check(args):
    rows = trace_rows(args.trace)
    expect = json.load(open(args.expect))
    out = {"messages": {}, "ticks_checked": {}}
    with open(args.mcap, "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        if summary is None or not summary.chunk_indexes:
            fail(f"{args.mcap}: no summary or no chunk index")
        out["chunks"] = len(summary.chunk_indexes)
        first = {}
        counts = {}
        for schema, channel, message in r.iter_messages(log_time_order=False):
            topic = channel.topic.lstrip("/")
            counts[topic] = counts.get(topic, 0) + 1
            if schema.encoding != "jsonschema" or channel.message_encoding != "json":
                fail(f"{channel.topic}: encoded {channel.message_encoding}/{schema.encoding}")
            if topic in COLUMNS or topic == "imu":
                m = json.loads(message.data)
                first.setdefault(topic, {}).setdefault(m["header"]["tick"], m)
            elif topic == "events":
                out.setdefault("event_names", []).append(json.loads(message.data)["name"])
        for stream, n in expect.items():
            got = counts.get(stream, 0)
            if got != n and not (args.prefix and got <= n):
                fail(f"/{stream}: {got} messages, the monitor received {n}")
        out["messages"] = counts
        for stream, cols in COLUMNS.items():
            ticks = first.get(stream, {})
            checked = 0
            for tick, m in ticks.items():
                if tick >= len(rows):
                    continue
                for col, f in cols.items():
                    if not same(rows[tick][col], field(m, f), col in INTEGERS):
                        fail(f"/{stream} tick {tick}: {col} {field(m, f)!r}, trace.csv {rows[tick][col]}")
                checked += 1
            out["ticks_checked"][stream] = checked
        # the IMU is in no trace column, but each shared altimeter sample
        # carries the IMU's reading of its tick (eq. 13's y_i)
        checked = 0
        for tick, m in first.get("imu", {}).items():
            a = first.get("altimeter", {}).get(tick)
            if a is None or a["shared_tick"] != tick:
                continue
            if a["shared"][2] != m["y_i"]:  # null (non-finite) equals null
                fail(f"/imu tick {tick}: y_i {m['y_i']!r}, /altimeter's shared y_i {a['shared'][2]!r}")
            checked += 1
        out["ticks_checked"]["imu"] = checked
        metadata = {m.name: dict(m.metadata) for m in r.iter_metadata()}
        out["attachments"] = sorted(a.name for a in r.iter_attachments())
    if args.scenario is not None:
        sc = metadata.get("scenario", {})
        parsed = tomllib.loads(sc.get("toml", ""))
        if sc.get("name") != args.scenario or parsed.get("name") != args.scenario:
            fail(f"the metadata's scenario is {sc.get('name')!r}, not {args.scenario!r}")
    out["metadata"] = {k: sorted(v) for k, v in metadata.items()}
    if args.events is not None:
        kinds = [json.loads(l)["event"] for l in open(args.events) if l.strip()]
        names = out.get("event_names", [])
        if sorted(names) != sorted(kinds):
            fail(f"/events: {len(names)} logs, events.jsonl {len(kinds)} lines")
        out["events"] = len(names)
    out.pop("event_names", None)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mcap")
    p.add_argument("--trace", required=True)
    p.add_argument("--expect", required=True)
    p.add_argument("--events")
    p.add_argument("--scenario")
    p.add_argument("--repair-from")
    args = p.parse_args()
    args.prefix = args.repair_from is not None
    repaired = None
    if args.prefix:
        repaired = repair(args.repair_from, args.mcap)
    out = check(args)
    if repaired is not None:
        out["repaired"] = {"messages": repaired[0], "cut_by": repaired[1]}
    print(json.dumps(out, sort_keys=True))


if __name__ == "__main__":
    main()
