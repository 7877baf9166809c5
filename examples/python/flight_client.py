"""A node of hoverguard's written in Python: it opens a live flight's
streams with iceoryx2's own Python package and the generated schemas, reads
every sample in place from shared memory, checks each one's checksum as
hoverguard's own consumers do, and writes what it received as JSON lines.

    python flight_client.py --run RUN --config ROOT/RUN/config/iceoryx2.toml \
        --out received.jsonl [--streams truth pose] [--until-tick K] [--seconds S]

RUN is the flight's run id (`runtime ps`), ROOT its iceoryx2 root
(`summary.json`'s `iceoryx2_root`). See docs/nodes.md.
"""

import argparse
import ctypes
import json
import os
import sys
import time

import iceoryx2 as iox2

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(HERE, "..", "..", "shm_schemas", "generated"))
import hoverguard_schemas as hg  # noqa: E402


def subscriber(node, run, stream):
    """The stream's service, opened as every hoverguard process opens it:
    its limits, and its schema version required."""
    sample_type, lim = hg.STREAMS[stream]
    verifier = iox2.AttributeVerifier.new().require(
        iox2.AttributeKey.new(hg.SCHEMA_ATTRIBUTE),
        iox2.AttributeValue.new(str(hg.SCHEMA_VERSION)),
    )
    service = (
        node.service_builder(iox2.ServiceName.new(hg.service_name(run, stream)))
        .publish_subscribe(sample_type)
        .max_publishers(lim.max_publishers)
        .max_subscribers(lim.max_subscribers)
        .history_size(lim.history)
        .subscriber_max_buffer_size(lim.subscriber_max_buffer)
        .subscriber_max_borrowed_samples(lim.max_borrowed)
        .open_with_attributes(verifier)
    )
    return sample_type, service.subscriber_builder().buffer_size(lim.subscriber_max_buffer).create()


def open_flight(config_path, run, streams, seconds=20.0):
    """An iceoryx2 node on the run's config and a subscriber to each of
    `streams` (a dict of name → (sample type, subscriber)), once the flight
    has made them."""
    config = iox2.config.from_file(iox2.FilePath.new(config_path))
    node = iox2.NodeBuilder.new().config(config).create(iox2.ServiceType.Ipc)
    end = time.monotonic() + seconds
    while True:
        try:
            return node, {s: subscriber(node, run, s) for s in streams}
        except Exception as e:  # iceoryx2's own error types: "not yet"
            if time.monotonic() > end:
                raise TimeoutError(f"flight {run}: cannot open {', '.join(streams)} after {seconds} s: {e!r}")
            time.sleep(0.05)


def fields(sample):
    """Every scalar field but the padding, and the header's."""
    out = {}
    for name, _ in type(sample)._fields_:
        v = getattr(sample, name)
        if name == "header":
            out.update({f"header.{n}": getattr(v, n) for n, _ in type(v)._fields_})
        elif not name.startswith("_") and isinstance(v, (int, float)):
            out[name] = v
        elif not name.startswith("_"):
            out[name] = list(v)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True)
    p.add_argument("--config", required=True, help="the run's config/iceoryx2.toml")
    p.add_argument("--out", required=True)
    p.add_argument("--streams", nargs="+", default=["truth", "pose"])
    p.add_argument("--until-tick", type=int, default=None, help="stop once every stream reached it")
    p.add_argument("--seconds", type=float, default=60.0, help="stop after this long at most")
    a = p.parse_args()
    if not os.path.isfile(a.config):
        print(f"flight_client: --config {a.config}: no such file", file=sys.stderr)
        return 2
    try:
        node, subs = open_flight(a.config, a.run, a.streams)
    except TimeoutError as e:
        print(f"flight_client: {e}", file=sys.stderr)
        return 1
    newest = {s: -1 for s in a.streams}
    refused = 0
    t_end = time.monotonic() + a.seconds
    with open(a.out, "w") as out:
        while time.monotonic() < t_end:
            for stream, (sample_type, sub) in subs.items():
                while True:
                    s = sub.receive()
                    if s is None:
                        break
                    # a copy, then the shared-memory sample goes back
                    v = sample_type.from_buffer_copy(s.payload().contents)
                    s.delete()
                    if hg.checksum(v) != v.header.checksum or v.header.schema_version != hg.SCHEMA_VERSION:
                        refused += 1
                        continue
                    newest[stream] = max(newest[stream], v.header.tick)
                    out.write(json.dumps({"stream": stream, **fields(v)}) + "\n")
            if a.until_tick is not None and min(newest.values()) >= a.until_tick:
                break
            time.sleep(0.005)
    print(json.dumps({"newest_tick": newest, "refused": refused}))
    return 0 if refused == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
