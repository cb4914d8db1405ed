#!/usr/bin/env python3
"""An independent ROS 2 (rmw_zenoh) client for chiron-bridge's tests.

It uses only PyPI's `eclipse-zenoh` and `rosbags` (in .deps/venv, made by scripts/setup-deps.sh):
nothing from the bridge's Rust code. Payloads are decoded/encoded by rosbags' CDR for
ROS 2 Jazzy, the attachment by zenoh-ext's serializer; every command prints one JSON object.

  ros_client.py echo   --connect EP --key KEY --type pkg/msg/T --seconds S
  ros_client.py tokens --connect EP --domain 0 [--wait S] [--min N]
  ros_client.py twist  --connect EP --key KEY --rate HZ --seconds S --vx .. --vy .. --wz ..
  ros_client.py query  --connect EP --key KEY --body JSON
  ros_client.py hash   --type pkg/msg/T
  ros_client.py router --listen EP          (a zenoh router, until SIGTERM)
"""
import argparse
import json
import sys
import time

import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)


def session(connect):
    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([connect]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def attachment(att):
    if att is None:
        return None
    seq, ts, gid = zenoh.ext.z_deserialize(
        tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], att
    )
    return int(seq), int(ts), bytes(gid).hex(), len(att.to_bytes())


def summarise(msg, typename):
    """The fields a test checks, per type."""
    if typename == "sensor_msgs/msg/JointState":
        return {
            "frame_id": msg.header.frame_id,
            "stamp": msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9,
            "name": list(msg.name),
            "position": [float(x) for x in msg.position],
            "velocity_len": len(msg.velocity),
            "effort_len": len(msg.effort),
        }
    if typename == "sensor_msgs/msg/Imu":
        o = msg.orientation
        return {"frame_id": msg.header.frame_id, "orientation": [o.x, o.y, o.z, o.w]}
    if typename == "geometry_msgs/msg/WrenchStamped":
        f = msg.wrench.force
        return {"frame_id": msg.header.frame_id, "force": [f.x, f.y, f.z]}
    if typename == "diagnostic_msgs/msg/DiagnosticArray":
        return {
            "status": [
                {
                    "level": int(s.level),
                    "name": s.name,
                    "message": s.message,
                    "values": {kv.key: kv.value for kv in s.values},
                }
                for s in msg.status
            ]
        }
    return {}


def cmd_echo(a):
    got = []
    errors = []

    def on_sample(sample):
        t = time.monotonic()
        payload = sample.payload.to_bytes()
        try:
            msg = TS.deserialize_cdr(payload, a.type)
            got.append((t, str(sample.key_expr), attachment(sample.attachment), summarise(msg, a.type), len(payload)))
        except Exception as e:  # a payload rosbags cannot decode is a test failure
            errors.append(repr(e))

    with session(a.connect) as s:
        sub = s.declare_subscriber(a.key, on_sample)
        time.sleep(a.seconds)
        sub.undeclare()
    out = {"count": len(got), "decode_errors": errors[:5], "decode_error_count": len(errors)}
    if got:
        seqs = [g[2][0] for g in got if g[2]]
        out.update(
            {
                "keys": sorted({g[1] for g in got}),
                "rate_hz": (len(got) - 1) / (got[-1][0] - got[0][0]) if len(got) > 1 else 0.0,
                "attachment_lengths": sorted({g[2][3] for g in got if g[2]}),
                "missing_attachments": sum(1 for g in got if g[2] is None),
                "seq_first": seqs[0] if seqs else None,
                "seq_steps": sorted({b - a for a, b in zip(seqs, seqs[1:])}),
                "gids": sorted({g[2][2] for g in got if g[2]}),
                "source_ts_lag_s": (time.time_ns() - got[-1][2][1]) * 1e-9 if got[-1][2] else None,
                "last": got[-1][3],
                "payload_len": got[-1][4],
            }
        )
    print(json.dumps(out))


def cmd_tokens(a):
    with session(a.connect) as s:
        deadline = time.monotonic() + a.wait
        keys = []
        while True:
            keys = sorted(
                str(r.ok.key_expr)
                for r in s.liveliness().get(f"@ros2_lv/{a.domain}/**", timeout=2.0)
                if r.ok is not None
            )
            if len(keys) >= a.min or time.monotonic() >= deadline:
                break
            time.sleep(0.2)
    print(json.dumps({"tokens": keys}))


def cmd_twist(a):
    Twist = TS.types["geometry_msgs/msg/Twist"]
    Vector3 = TS.types["geometry_msgs/msg/Vector3"]
    msg = Twist(linear=Vector3(x=a.vx, y=a.vy, z=0.0), angular=Vector3(x=0.0, y=0.0, z=a.wz))
    payload = bytes(TS.serialize_cdr(msg, "geometry_msgs/msg/Twist"))
    # --vary: alternate between vx and vx/2 on every message, so each one is a new command
    # (a flood of changing values, the worst case for the bridge's rate limit).
    alt = msg
    if a.vary:
        alt = Twist(linear=Vector3(x=a.vx / 2, y=a.vy, z=0.0), angular=Vector3(x=0.0, y=0.0, z=a.wz))
    payloads = [payload, bytes(TS.serialize_cdr(alt, "geometry_msgs/msg/Twist"))]
    last_put = 0
    gid = bytes(range(16))
    sent = 0
    with session(a.connect) as s:
        pub = s.declare_publisher(a.key)
        time.sleep(0.3)  # let the declaration reach the router
        period = 1.0 / a.rate
        t0 = time.monotonic()
        nxt = t0
        while True:
            now = time.monotonic()
            if now - t0 >= a.seconds:
                break
            if now < nxt:
                if nxt - now > 0.002:
                    time.sleep(nxt - now - 0.001)
                continue
            sent += 1
            att = zenoh.ext.z_serialize(
                (zenoh.ext.Int64(sent), zenoh.ext.Int64(time.time_ns()), gid)
            )
            pub.put(payloads[sent % 2], attachment=att)
            last_put = time.time_ns()
            nxt += period
            if nxt < now - 0.05:  # fell far behind: do not burst to catch up
                nxt = now
        elapsed = time.monotonic() - t0
        pub.undeclare()
    print(json.dumps({"sent": sent, "seconds": elapsed, "rate_hz": sent / elapsed,
                      "last_put_unix_ns": last_put}))


def cmd_query(a):
    with session(a.connect) as s:
        time.sleep(0.3)
        replies = []
        for r in s.get(a.key, payload=a.body.encode(), timeout=a.timeout,
                       target=zenoh.QueryTarget.ALL_COMPLETE):
            if r.ok is not None:
                replies.append(json.loads(r.ok.payload.to_bytes()))
            else:
                replies.append({"zenoh_error": r.err.payload.to_bytes().decode(errors="replace")})
    print(json.dumps({"replies": replies}))


def cmd_router(a):
    import signal

    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([a.listen]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    with zenoh.open(conf) as s:
        print(json.dumps({"event": "router_ready", "zid": str(s.zid())}), flush=True)
        while not stop:
            time.sleep(0.05)


def cmd_hash(a):
    print(json.dumps({"type": a.type, "hash": TS.hash_rihs01(a.type)}))


def main():
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="cmd", required=True)
    # The options every client command shares: the router to connect to and the key to use.
    connect = argparse.ArgumentParser(add_help=False)
    connect.add_argument("--connect", required=True)
    keyed = argparse.ArgumentParser(add_help=False, parents=[connect])
    keyed.add_argument("--key", required=True)
    e = sub.add_parser("echo", parents=[keyed])
    e.add_argument("--type", required=True)
    e.add_argument("--seconds", type=float, default=2.0)
    t = sub.add_parser("tokens", parents=[connect])
    t.add_argument("--domain", type=int, default=0)
    t.add_argument("--wait", type=float, default=5.0)
    t.add_argument("--min", type=int, default=1)
    w = sub.add_parser("twist", parents=[keyed])
    w.add_argument("--rate", type=float, default=20.0)
    w.add_argument("--seconds", type=float, default=2.0)
    for axis in ("--vx", "--vy", "--wz"):
        w.add_argument(axis, type=float, default=0.0)
    w.add_argument("--vary", action="store_true")
    q = sub.add_parser("query", parents=[keyed])
    q.add_argument("--body", required=True)
    q.add_argument("--timeout", type=float, default=5.0)
    h = sub.add_parser("hash")
    h.add_argument("--type", required=True)
    r = sub.add_parser("router")
    r.add_argument("--listen", required=True)
    a = p.parse_args()
    {"router": cmd_router, "echo": cmd_echo, "tokens": cmd_tokens, "twist": cmd_twist, "query": cmd_query, "hash": cmd_hash}[a.cmd](a)


if __name__ == "__main__":
    sys.exit(main())
