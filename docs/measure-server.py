#!/usr/bin/env python3
"""Measure the session server the way issue 3 asks, and print the figures.

    python3 docs/measure-server.py [--seconds 60] [--out docs/server-figures.json]

1. `carpal bench rt` for N s on an idle machine (the control loop beside a plain
   tokio::time::interval loop, in one run).
2. `carpal serve` on the wall clock with a 30-minute Group 1 session running, and wrk driving
   GET /api/v1/sessions/{id} with 64 connections for N s; meanwhile `carpal bench rt` runs
   again, the server's memory (VmRSS) is sampled, and the session's own loop timing is read
   afterwards (the server's control thread under that load).
3. E-stop latency with the load still on: 200 e-stops while idle and 20 while a session runs,
   sent on a kept-alive connection (as the dashboard does) and timed from the request sent to
   the moment the control thread commanded the safe state (its CLOCK_MONOTONIC timestamp,
   `safe_state_at_ns` in the answer; Python's time.monotonic_ns() reads the same clock), and
   also to the answer received.

Needs wrk (Debian package `wrk`; installed with apt-get if missing) and a release build.
"""

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import http.client
import urllib.parse
import urllib.request

from measure_common import CARPAL, ROOT, Server, report  # beside this script


def sh(*args, **kw):
    return subprocess.run(args, check=True, **kw)


def ensure_tools():
    if shutil.which("wrk") is None:
        sh("apt-get", "install", "-y", "-q", "wrk", stdout=subprocess.DEVNULL)
    sh("cargo", "build", "--release", "--bin", "carpal", cwd=ROOT)


def bench_rt(seconds):
    out = subprocess.run([CARPAL, "bench", "rt", "--seconds", str(seconds), "--json"],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def session(srv, patient, seconds):
    s = srv.call("POST", "/sessions", {
        "patient_id": patient, "trajectory": "group1", "controller": "dlfnn-ntsmc",
        "duration_s": seconds,
        "bounds": {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
                   "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}})
    return s["id"]


def wrk(url, token, seconds):
    out = subprocess.run(["wrk", "-t2", "-c64", f"-d{seconds}s", "--latency",
                          "-H", f"Authorization: Bearer {token}", url],
                         check=True, capture_output=True, text=True).stdout
    lat = dict(re.findall(r"^\s+(50|75|90|99)%\s+(\S+)", out, re.M))
    rps = re.search(r"Requests/sec:\s+(\S+)", out)
    non2xx = re.search(r"Non-2xx or 3xx responses:\s+(\d+)", out)

    def ms(v):
        m = re.match(r"([\d.]+)(us|ms|s)", v)
        return float(m.group(1)) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[m.group(2)]
    return {"p50_ms": ms(lat["50"]), "p99_ms": ms(lat["99"]),
            "requests_per_s": float(rps.group(1)),
            "non_2xx": int(non2xx.group(1)) if non2xx else 0, "raw": out}


def pct(xs, p):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(p * (len(xs) - 1))))]


def estops(srv, patient, idle_n, running_n):
    u = urllib.parse.urlparse(srv.base)
    conn = http.client.HTTPConnection(u.hostname, u.port, timeout=30)
    headers = {"Authorization": "Bearer " + srv.token}

    def estop():
        t0 = time.monotonic_ns()
        conn.request("POST", u.path + "/estop", headers=headers)
        r = json.loads(conn.getresponse().read())
        t1 = time.monotonic_ns()
        assert r["device"]["state"] == "estop", r
        return (r["safe_state_at_ns"] - t0) / 1e6, (t1 - t0) / 1e6

    safe, answer = {"idle": [], "running": []}, {"idle": [], "running": []}
    for _ in range(idle_n):
        a, b = estop()
        safe["idle"].append(a)
        answer["idle"].append(b)
        srv.call("POST", "/device/reset")
    for _ in range(running_n):
        sid = session(srv, patient, 60)
        srv.call("POST", f"/sessions/{sid}/start")
        time.sleep(0.5)
        a, b = estop()
        safe["running"].append(a)
        answer["running"].append(b)
        srv.call("POST", "/device/reset")
    out = {"n_idle": idle_n, "n_running": running_n}
    for k in ("idle", "running"):
        out[f"{k}_to_safe_state_p50_ms"] = pct(safe[k], 0.5)
        out[f"{k}_to_safe_state_p99_ms"] = pct(safe[k], 0.99)
        out[f"{k}_to_safe_state_max_ms"] = max(safe[k])
        out[f"{k}_to_answer_p99_ms"] = pct(answer[k], 0.99)
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--out", default=None)
    a = ap.parse_args()
    ensure_tools()
    res = {"seconds": a.seconds}
    print(f"bench rt, idle, {a.seconds} s ...", file=sys.stderr)
    res["bench_idle"] = bench_rt(a.seconds)

    d = tempfile.mkdtemp()
    srv = Server(os.path.join(d, "carpal.db"))
    res["rss_idle_mib"] = srv.rss_mib()
    patient = srv.call("POST", "/patients", {
        "code": "LOAD-1", "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                                     "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})["id"]
    sid = session(srv, patient, 1800)
    srv.call("POST", f"/sessions/{sid}/start")
    time.sleep(1)
    print(f"wrk -c64 on GET /sessions/{sid} + bench rt, {a.seconds} s ...", file=sys.stderr)
    rss = []
    bench = {}
    t = threading.Thread(target=lambda: bench.update(bench_rt(a.seconds)))
    t.start()
    sampler_stop = threading.Event()

    def sample_rss():
        while not sampler_stop.wait(1.0):
            rss.append(srv.rss_mib())
    threading.Thread(target=sample_rss, daemon=True).start()
    load = wrk(f"{srv.base}/sessions/{sid}", srv.token, a.seconds)
    t.join()
    sampler_stop.set()
    res["bench_loaded"] = bench
    res["rest_under_load"] = {k: v for k, v in load.items() if k != "raw"}
    res["rss_running_max_mib"] = max(rss) if rss else None

    print("e-stop latency under load ...", file=sys.stderr)
    holder = {}
    lt = threading.Thread(target=lambda: holder.update(
        wrk(f"{srv.base}/patients", srv.token, 30)))
    lt.start()
    time.sleep(1)
    s = srv.call("POST", f"/sessions/{sid}/stop")
    res["session_timing_under_load"] = s["timing"]
    res["session_samples"] = s["samples"]
    res["session_dropped_samples"] = s["dropped_samples"]
    res["estop"] = estops(srv, patient, 200, 20)
    lt.join()
    srv.stop()
    shutil.rmtree(d, ignore_errors=True)
    report(res, a.out)


if __name__ == "__main__":
    main()
