#!/usr/bin/env python3
"""Measure the cross-node e-stop (issue 15): an e-stop sent to one node for a robot that
another node drives, against the same e-stop sent to the robot's own node.

    python3 docs/measure-cross-estop.py [--n 100] [--bin target/debug/carpal]
                                        [--db postgres://…] [--out docs/cross-estop.json]

Two `carpal serve` nodes on the wall clock (simulated robots at 1 kHz), robot-a and robot-b, on
one PostgreSQL database (--db; by default a throwaway cluster of tests/postgres/cluster.sh).
Each round starts a 60 s session on robot-a, waits 0.3 s, and e-stops it, alternately
- direct: `POST /api/v1/estop` to robot-a's node;
- relayed: `POST /api/v1/robots/robot-a/estop` to robot-b's node, which asks robot-a's node.
Timed from the moment the client sends (time.monotonic_ns(), CLOCK_MONOTONIC) to the moment
robot-a's control thread commanded the safe state (`safe_state_at_ns` in the answer, the same
clock: one machine), to the answer received, and to the moment robot-b's node first lists
robot-a as `estop` in `GET /robots` (polled every 10 ms: what another node's dashboard can
show, before its own 0.5 s reading interval). Kept-alive connections, as a dashboard has.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from measure_common import ROOT, Node, stats  # noqa: E402
from measure_host import commit, command, load  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=100, help="rounds of each kind")
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "debug", "carpal"))
    ap.add_argument("--db", help="a PostgreSQL URL (default: a throwaway cluster)")
    ap.add_argument("--out", default=os.path.join(ROOT, "docs", "cross-estop.json"))
    args = ap.parse_args()
    cluster = None
    db = args.db
    if not db:
        cluster = tempfile.mkdtemp(prefix="carpal-estop-pg.", dir="/tmp")
        base = subprocess.check_output(
            ["bash", os.path.join(ROOT, "tests", "postgres", "cluster.sh"), "start", cluster],
            text=True).strip()
        subprocess.check_call(["psql", "-qX", base, "-c", "CREATE DATABASE estop"])
        db = base.replace("/postgres?", "/estop?")
    a = b = None
    try:
        a = Node(args.bin, db, "robot-a")
        b = Node(args.bin, db, "robot-b")
        patient = a.call("POST", "/patients", {
            "code": "P-ESTOP", "notes": "",
            "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                       "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})["id"]
        body = {"patient_id": patient, "trajectory": "group1", "controller": "dlfnn-ntsmc",
                "duration_s": 60, "robot": "robot-a",
                "bounds": {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
                           "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}}
        out = {k: {"safe": [], "answer": [], "seen_elsewhere": []} for k in ("direct", "relayed")}
        for i in range(2 * args.n):
            kind = "direct" if i % 2 == 0 else "relayed"
            sid = a.call("POST", "/sessions", body)["id"]
            a.call("POST", f"/sessions/{sid}/start")
            time.sleep(0.3)
            t0 = time.monotonic_ns()
            if kind == "direct":
                r = a.call("POST", "/estop")
            else:
                r = b.call("POST", "/robots/robot-a/estop")
            t1 = time.monotonic_ns()
            assert r["device"]["state"] == "estop", r
            out[kind]["safe"].append((r["safe_state_at_ns"] - t0) / 1e6)
            out[kind]["answer"].append((t1 - t0) / 1e6)
            while True:
                a_row = [r for r in b.call("GET", "/robots") if r["name"] == "robot-a"][0]
                if a_row["state"] == "estop":
                    break
                assert time.monotonic_ns() - t0 < 10e9, a_row
                time.sleep(0.01)
            out[kind]["seen_elsewhere"].append((time.monotonic_ns() - t0) / 1e6)
            for _ in range(500):
                if a.call("GET", f"/sessions/{sid}")["status"] != "running":
                    break
                time.sleep(0.01)
            a.call("POST", "/device/reset")
        figures = {k: {m: stats(v) for m, v in d.items()} for k, d in out.items()}
        result = {"command": command(sys.argv[0]), "commit": commit(args.out), "load_before": load(),
                  "binary": args.bin, "figures_ms": figures,
                  "what": "client send -> robot-a's safe state commanded (safe), -> "
                          "answer received (answer), -> robot-b's GET /robots lists robot-a "
                          "in estop (seen_elsewhere); direct to robot-a's node, or relayed "
                          "by robot-b's node"}
        with open(args.out, "w") as f:
            json.dump(result, f, indent=1)
        print(json.dumps(figures, indent=1))
    finally:
        for n in (a, b):
            if n:
                n.stop()
        if cluster:
            subprocess.call(["bash", os.path.join(ROOT, "tests", "postgres", "cluster.sh"),
                             "stop", cluster])


if __name__ == "__main__":
    main()
