#!/usr/bin/env python3
"""Prints a hoverguard flight record (<out>/records/<service>.<incarnation>),
one entry a line: the format of runtime/src/record.rs, read with the
standard library alone."""
import struct
import sys

KINDS = {1: "held", 2: "restart", 3: "ingress", 4: "fault", 5: "let_overrun", 6: "skipped", 255: "end"}


def read(path):
    b = open(path, "rb").read()
    if b[:8] != b"HGRECORD":
        raise SystemExit(f"{path}: not a flight record")
    version, incarnation = struct.unpack_from("<II", b, 8)
    at = 16
    n = b[at]
    service = b[at + 1 : at + 1 + n].decode()
    at += 1 + n
    yield {"service": service, "incarnation": incarnation, "version": version}
    while at < len(b):
        kind, size = struct.unpack_from("<BI", b, at)
        p = b[at + 5 : at + 5 + size]
        if len(p) < size:
            raise SystemExit(f"{path}: cut short at byte {at}")
        at += 5 + size
        yield {"kind": KINDS.get(kind, kind), **fields(kind, p)}


def fields(kind, p):
    def s(i):
        return p[i + 1 : i + 1 + p[i]].decode(), i + 1 + p[i]

    if kind == 255:
        return dict(zip(("entries", "lost", "hash"), struct.unpack_from("<QQQ", p)))
    node, i = s(0)
    if kind == 1:
        stream, i = s(i)
        release, want, used = struct.unpack_from("<QQQ", p, i)
        return {"node": node, "stream": stream, "release": release, "want": want,
                "used": None if used == 2**64 - 1 else used}
    if kind == 2:
        resume, first = struct.unpack_from("<QQ", p, i)
        return {"node": node, "resume": resume, "first": first, "state_bytes": len(p) - i - 16}
    if kind == 3:
        (tick,) = struct.unpack_from("<Q", p, i)
        return {"node": node, "tick": tick, "bytes": p[i + 8 :]}
    if kind == 4:
        what, i = s(i)
        (tick,) = struct.unpack_from("<Q", p, i)
        return {"node": node, "kind": what, "tick": tick}
    if kind == 5:
        tick, by_ns = struct.unpack_from("<QQ", p, i)
        return {"node": node, "tick": tick, "by_ns": by_ns}
    if kind == 6:
        (release,) = struct.unpack_from("<Q", p, i)
        return {"node": node, "release": release}
    return {"payload": p}


if __name__ == "__main__":
    for path in sys.argv[1:]:
        for e in read(path):
            print(e)
