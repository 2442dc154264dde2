#!/usr/bin/env python3
"""The clinic load test (issue 15): several `carpal serve` nodes on this machine, each driving a
simulated robot on the wall clock (1 kHz), against one PostgreSQL database.

    python3 docs/measure-clinic.py [--nodes 4] [--session-s 600] [--bin target/release/carpal]
                                   [--db postgres://…] [--out docs/clinic.json]

- `--nodes` nodes (robot-1 … robot-N) each run one session of `--session-s` seconds (Group 1,
  DLFNN-NTSMC), all at once.
- One more node, robot-estop, is where e-stops land: every 10 s it starts a 60 s session, and
  0.5 s later it is e-stopped, alternately directly (`POST /estop` on its own node) and relayed
  (`POST /robots/robot-estop/estop` sent to robot-1's node). Timed from the client's send to
  the safe state the control thread commanded (`safe_state_at_ns`, CLOCK_MONOTONIC, one
  machine) and to the answer.
- A dashboard per node, polling what the dashboard polls, every 0.5 s on one kept-alive
  connection: `GET /robots`, `GET /device`, `GET /sessions/{id}` of its robot's session and
  `GET /sessions?limit=20`. Each request is timed by the client (Python, so its own overhead
  is in the figure). The live WebSocket is not part of this load.
- At the end: each session's status, samples stored and dropped against the periods it ran, its
  control loop's wake-up p99 and late share (periods woken more than 1 ms late); the database's
  growth (`pg_database_size`, which includes the e-stop node's short records) per robot-hour
  of session, and the long sessions' sample chunks and stored decimated series per
  session-second; every node's `GET /metrics` counters
  of samples lost and storage errors; and the report's decimated series of each session, timed.
By default the database is a throwaway cluster of tests/postgres/cluster.sh in /tmp.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
import urllib.parse

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from measure_common import ROOT, Node, stats  # noqa: E402
from measure_host import commit, command, load  # noqa: E402

CLUSTER = os.path.join(ROOT, "tests", "postgres", "cluster.sh")
BOUNDS = {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
          "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}


def db_size(url, name):
    out = subprocess.check_output(
        ["psql", "-qAtX", url, "-c", f"SELECT pg_database_size('{name}')"], text=True)
    return int(out.strip())


def stored_bytes(url, ids):
    """Bytes of sample chunks and of stored decimated series of the sessions `ids`."""
    q = ("SELECT (SELECT SUM(length(data)) FROM sample_chunks WHERE session_id IN ({0})), "
         "(SELECT SUM(length(data)) FROM session_envelopes WHERE session_id IN ({0}))")
    out = subprocess.check_output(
        ["psql", "-qAtX", url, "-c", q.format(",".join(map(str, ids)))], text=True)
    chunks, series = out.strip().split("|")
    return int(chunks or 0), int(series or 0)


def dashboard(node, session_id, stop, times, errors):
    c = node.client()
    paths = ["/robots", "/device", "/sessions?limit=20"]
    if session_id is not None:
        paths.insert(2, f"/sessions/{session_id}")
    while not stop.is_set():
        t_cycle = time.monotonic()
        for p in paths:
            t0 = time.monotonic_ns()
            try:
                c.call("GET", p)
            except Exception as e:  # noqa: BLE001 - counted and reported
                errors.append(f"{node.robot} GET {p}: {e}")
                c = node.client()
                continue
            times.setdefault(p.split("?")[0].replace(str(session_id), "{id}"), []).append(
                (time.monotonic_ns() - t0) / 1e6)
        time.sleep(max(0.0, 0.5 - (time.monotonic() - t_cycle)))


def estops(target, relay, patient, stop, out):
    own, other = target.client(), relay.client()
    body = {"patient_id": patient, "trajectory": "group1", "controller": "dlfnn-ntsmc",
            "duration_s": 60, "robot": target.robot, "bounds": BOUNDS}
    i = 0
    while not stop.is_set():
        kind = "direct" if i % 2 == 0 else "relayed"
        i += 1
        t_round = time.monotonic()
        sid = own.call("POST", "/sessions", body)["id"]
        own.call("POST", f"/sessions/{sid}/start")
        time.sleep(0.5)
        t0 = time.monotonic_ns()
        if kind == "direct":
            r = own.call("POST", "/estop")
        else:
            r = other.call("POST", f"/robots/{target.robot}/estop")
        t1 = time.monotonic_ns()
        assert r["device"]["state"] == "estop", r
        out[kind]["safe"].append((r["safe_state_at_ns"] - t0) / 1e6)
        out[kind]["answer"].append((t1 - t0) / 1e6)
        for _ in range(500):
            if own.call("GET", f"/sessions/{sid}")["status"] != "running":
                break
            time.sleep(0.01)
        own.call("POST", "/device/reset")
        stop.wait(max(0.0, 10.0 - (time.monotonic() - t_round)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--nodes", type=int, default=4, help="nodes running long sessions")
    ap.add_argument("--session-s", type=float, default=600.0)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "carpal"))
    ap.add_argument("--db", help="a PostgreSQL URL of an empty database (default: a throwaway "
                                 "cluster)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "clinic.json"))
    args = ap.parse_args()
    cluster = None
    db = args.db
    if not db:
        cluster = tempfile.mkdtemp(prefix="carpal-clinic-pg.", dir="/tmp")
        base = subprocess.check_output(["bash", CLUSTER, "start", cluster], text=True).strip()
        subprocess.check_call(["psql", "-qX", base, "-c", "CREATE DATABASE clinic"])
        db = base.replace("/postgres?", "/clinic?")
    dbname = urllib.parse.urlparse(db).path.lstrip("/")
    nodes = []
    stop = threading.Event()
    threads = []
    try:
        for i in range(args.nodes):
            nodes.append(Node(args.bin, db, f"robot-{i + 1}"))
        target = Node(args.bin, db, "robot-estop")
        nodes.append(target)
        c = nodes[0].client()
        patients = [c.call("POST", "/patients", {
            "code": f"P-LOAD-{i + 1}", "notes": "",
            "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                       "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})["id"]
            for i in range(args.nodes + 1)]
        sessions = []
        for n, p in zip(nodes[:-1], patients):
            sessions.append(c.call("POST", "/sessions", {
                "patient_id": p, "trajectory": "group1", "controller": "dlfnn-ntsmc",
                "duration_s": args.session_s, "robot": n.robot, "bounds": BOUNDS})["id"])
        size0 = db_size(db, dbname)
        load0 = load()
        times, errors = {}, []
        est = {k: {"safe": [], "answer": []} for k in ("direct", "relayed")}
        for n, sid in zip(nodes[:-1], sessions):
            n.client().call("POST", f"/sessions/{sid}/start")
        t_start = time.monotonic()
        for n, sid in zip(nodes, sessions + [None]):
            th = threading.Thread(target=dashboard, args=(n, sid, stop, times, errors),
                                  daemon=True)
            th.start()
            threads.append(th)
        th = threading.Thread(target=estops, args=(target, nodes[0], patients[-1], stop, est),
                              daemon=True)
        th.start()
        threads.append(th)
        ends = {}
        while len(ends) < len(sessions):
            time.sleep(2.0)
            elapsed = time.monotonic() - t_start
            for n, sid in zip(nodes, sessions):
                if sid in ends:
                    continue
                s = n.client().call("GET", f"/sessions/{sid}")
                if s["status"] != "running":
                    ends[sid] = s
            print(f"\r{elapsed:6.0f} s of {args.session_s:.0f}: {len(ends)} of "
                  f"{len(sessions)} sessions ended, {len(est['direct']['safe']) + len(est['relayed']['safe'])} e-stops",
                  end="", file=sys.stderr, flush=True)
            assert elapsed < args.session_s + 120, "sessions did not end"
        print(file=sys.stderr)
        stop.set()
        for th in threads:
            th.join(timeout=90)
        load1 = load()
        time.sleep(3.0)  # the last chunks and the stored series
        size1 = db_size(db, dbname)
        chunk_bytes, series_bytes = stored_bytes(db, sessions)
        per_session = []
        for n, sid in zip(nodes, sessions):
            s = ends[sid]
            t = s.get("timing") or {}
            t0 = time.monotonic_ns()
            d = n.client().call("GET", f"/sessions/{sid}/samples/decimated?columns=1200")
            decimated_ms = (time.monotonic_ns() - t0) / 1e6
            per_session.append({
                "robot": n.robot, "id": sid, "status": s["status"], "reason": s.get("reason"),
                "samples": s["samples"], "dropped_samples": s["dropped_samples"],
                "periods": t.get("periods"),
                "samples_plus_dropped_equals_periods":
                    s["samples"] + s["dropped_samples"] == t.get("periods"),
                "wake_p50_us": t.get("wake_p50_us"), "wake_p99_us": t.get("wake_p99_us"),
                "wake_max_us": t.get("wake_max_us"), "late_periods": t.get("overruns"),
                "late_share": (t.get("overruns", 0) / t["periods"]) if t.get("periods") else None,
                "decimated_1200_ms": round(decimated_ms, 1),
                "decimated_columns": len(d["t_s"]) // 2})
        counters = {}
        for n in nodes:
            text = n.client().call("GET", "/metrics", raw=True).decode()
            for line in text.splitlines():
                for name in ("carpal_samples_lost_total", "carpal_storage_write_errors_total",
                             "carpal_samples_written_total", "carpal_loop_late_periods_total",
                             "carpal_loop_periods_total"):
                    if line.startswith(name + "{"):
                        counters.setdefault(n.robot, {})[name] = float(line.split()[-1])
        robot_hours = len(sessions) * args.session_s / 3600.0
        result = {
            "command": command(sys.argv[0]), "commit": commit(args.out),
            "load_before": load0, "load_after": load1, "binary": args.bin,
            "nodes": len(nodes), "session_nodes": len(sessions), "session_s": args.session_s,
            "sessions": per_session,
            "samples_lost_total": sum(p["dropped_samples"] for p in per_session),
            "metrics_counters": counters,
            "rest_ms": {p: stats(v) for p, v in sorted(times.items())},
            "rest_all_ms": stats([x for v in times.values() for x in v]),
            "rest_errors": errors[:20], "rest_error_count": len(errors),
            "estop_ms": {k: {m: stats(v) for m, v in d.items()} for k, d in est.items()},
            "database_bytes": {"before": size0, "after": size1, "robot_hours": robot_hours,
                               "per_robot_hour": round((size1 - size0) / robot_hours),
                               "sample_chunks_per_session_s":
                                   round(chunk_bytes / (len(sessions) * args.session_s)),
                               "decimated_series_per_session_s":
                                   round(series_bytes / (len(sessions) * args.session_s))},
        }
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        print(json.dumps({k: v for k, v in result.items() if k != "sessions"}, indent=1))
        for p in per_session:
            print(json.dumps(p))
    finally:
        stop.set()
        for n in nodes:
            n.stop()
        if cluster:
            subprocess.call(["bash", CLUSTER, "stop", cluster])


if __name__ == "__main__":
    main()
