#!/usr/bin/env python3
"""Measure the serial path the way issue 5 asks, and print the figures as JSON.

    python3 docs/measure-serial.py [--seconds 60] [--bench-seconds 30] [--out FILE]

1. `carpal devsim --pty` and `carpal serve --clock wall --device serial:PTY`; a Group 1 session
   of N s started through the REST API; then GET /device (the link's counters: measurements
   received, lost from the sequence numbers, rejected chunks) and the session (metrics, loop
   timing). The emulator's own counters (`stats` on its stdin: frames written, frames it could
   not write, how late its 1 kHz loop ran) tell 'never sent' from 'sent but lost on the way'.
2. The same session on the in-process simulated robot (`--clock virtual`) for the RMSE.
3. `carpal bench serial --seconds M` against a fresh devsim.
4. The session of 1. again with two busy loops beside it (`--hogs`, 2 by default; 0 skips it).
5. `pty_delivery`: how long the kernel takes to hand a pty's bytes to a reader, with the writer
   and the reader SCHED_FIFO when permitted (as the emulator and the host's reader thread are),
   so that what remains is the kernel's tty worker (an ordinary SCHED_OTHER kworker). The link
   times out after 90 ms without a frame: a machine where this goes past 90 ms faults sessions
   `device timed out` (what tests/serial needs from the machine).

The load average (`/proc/loadavg`) is recorded before and after each part, and the commit and
the command with the whole: this is a shared 2-core VM where others compile. Needs a release
build (`cargo build --release`). docs/serial-figures.json is this script's output, unedited:

    python3 docs/measure-serial.py --out docs/serial-figures.json
"""

import argparse
import json
import os
import pty
import subprocess
import sys
import tempfile
import threading
import time
import queue
import urllib.error

from measure_common import CARPAL, Server, report  # beside this script
from measure_host import command, commit, load, steal_ms, with_busy_loops


class Devsim:
    def __init__(self):
        self.proc = subprocess.Popen([CARPAL, "devsim", "--pty"], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, bufsize=1)
        self.lines = queue.Queue()
        first = self.proc.stdout.readline()
        assert first.startswith("pty: "), first
        self.path = first.split()[1]
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self):
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def stats(self):
        """The emulator's counters, or None if it does not know `stats`."""
        self.proc.stdin.write("stats\n")
        self.proc.stdin.flush()
        deadline = time.time() + 5
        while time.time() < deadline:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                continue
            if line.startswith("ok: stats "):
                return json.loads(line[len("ok: stats "):])
            if line.startswith("ok: stats"):
                return None
        return None

    def stop(self):
        self.proc.kill()
        self.proc.wait()


class Session(Server):
    """A server that runs the measured Group 1 session."""

    def session(self, seconds):
        """Run a Group 1 session of `seconds`; returns the finished session."""
        p = self.call("POST", "/patients", {
            "code": "P-MEAS", "notes": "measure-serial",
            "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
                       "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})
        s = self.call("POST", "/sessions", {
            "patient_id": p["id"], "trajectory": "group1", "controller": "dlfnn-ntsmc",
            "duration_s": seconds,
            "bounds": {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
                       "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}},
            "scheduled_for": "2026-12-12T10:00:00Z"})
        # The link may have faulted while idle (a saturated machine): say so, clear it, start.
        idle_fault = self.call("GET", "/device")["fault"]
        if idle_fault:
            self.call("POST", "/device/reset")
        try:
            self.call("POST", f"/sessions/{s['id']}/start")
        except urllib.error.HTTPError as e:
            return {"status": "not started", "reason": json.loads(e.read()).get("detail"),
                    "idle_fault": idle_fault}
        while True:
            r = self.call("GET", f"/sessions/{s['id']}")
            if r["status"] != "running":
                return dict(r, idle_fault=idle_fault)
            time.sleep(0.5)



def published_after(srv):
    """GET /device once the control thread has published its counters twice more (it does
    every 1000 periods; `timing.periods` is stored first): they include all that happened
    before the call."""
    p0 = srv.call("GET", "/device")["timing"]["periods"]
    while True:
        d = srv.call("GET", "/device")
        if d["timing"]["periods"] >= p0 + 2000:
            return d
        time.sleep(0.1)


def serial_session(seconds):
    dev = Devsim()
    tmp = tempfile.mkdtemp()
    try:
        srv = Session(os.path.join(tmp, "carpal.db"), "--clock", "wall", "--device", "serial:" + dev.path)
    except BaseException:
        dev.stop()
        raise
    try:
        # Both windows open here: the host's counters as published after this call (not the
        # start-up's), then the emulator's.
        before = published_after(srv)["link"]
        emu_before = dev.stats()
        load0, steal0 = load(), steal_ms()
        s = srv.session(seconds)
        load1, steal1 = load(), steal_ms()
        after = published_after(srv)["link"]
        emu_after = dev.stats()
    finally:
        srv.stop()
        dev.stop()
    d = {k: after[k] - before[k] for k in after}
    out = {
        "seconds": seconds,
        "fault_before_start": s.get("idle_fault"),
        "load_before": load0,
        "load_after": load1,
        "steal_ms": steal1 - steal0,
        "status": s["status"],
        "reason": s.get("reason"),
        "samples": s.get("samples"),
        "metrics": {j: s["metrics"][j] for j in ("FE", "AA")} if s.get("metrics") else None,
        "timing": s.get("timing"),
        "link_during_session": d,
        "lost_share": d["lost"] / max(1, d["measurements"] + d["lost"]),
    }
    if emu_before is not None and emu_after is not None:
        out["emulator_during_session"] = {
            k: (emu_after[k] - emu_before[k]) if not k.endswith("_max_us") else emu_after[k]
            for k in emu_after}
    return out


def sim_session(seconds):
    tmp = tempfile.mkdtemp()
    srv = Session(os.path.join(tmp, "carpal.db"), "--clock", "virtual")
    try:
        s = srv.session(seconds)
    finally:
        srv.stop()
    return {j: s["metrics"][j] for j in ("FE", "AA")}


def bench_serial(seconds):
    dev = Devsim()
    try:
        load0, steal0 = load(), steal_ms()
        run = subprocess.run([CARPAL, "bench", "serial", "--port", dev.path,
                              "--seconds", str(seconds)], capture_output=True, text=True)
        load1, steal1 = load(), steal_ms()
        emu = dev.stats()
    finally:
        dev.stop()
    # A bench the link failed (`error: read: device timed out` on a saturated machine) is a
    # result too.
    r = json.loads(run.stdout) if run.returncode == 0 else {"error": run.stderr.strip()}
    r["load_before"], r["load_after"], r["steal_ms"] = load0, load1, steal1 - steal0
    if emu is not None:
        r["emulator"] = emu
    return r


def fifo(priority):
    """SCHED_FIFO at `priority` for the calling thread; False when not permitted."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except PermissionError:
        return False


def pty_delivery(seconds):
    """Delay from a write on a pty's master to the bytes read on its slave (ms), one write per
    ms for `seconds`. The writer is a child process (no GIL shared with the reader)."""
    master, slave = pty.openpty()
    subprocess.run(["stty", "raw", "-echo"], stdin=slave, check=True)
    load0 = load()
    writer = os.fork()
    if writer == 0:
        fifo(60)  # the emulator's priority
        t0 = time.monotonic_ns()
        k = 0
        while time.monotonic_ns() - t0 < seconds * 1e9:
            k += 1
            deadline = t0 + k * 1_000_000
            while time.monotonic_ns() < deadline:
                time.sleep(0.0002)
            os.write(master, b"%d\n" % time.monotonic_ns())
        os.write(master, b"end\n")
        os._exit(0)
    realtime = fifo(70)  # the host's reader thread's
    delays, buf = [], b""
    while True:
        buf += os.read(slave, 4096)
        now = time.monotonic_ns()
        *lines, buf = buf.split(b"\n")
        done = b"end" in lines
        lines = lines[:lines.index(b"end")] if done else lines
        delays += [(now - int(x)) / 1e6 for x in lines]
        if done:
            break
    os.waitpid(writer, 0)
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    os.close(master)
    os.close(slave)
    d = sorted(delays)
    return {"seconds": seconds, "sched_fifo": realtime, "load_before": load0,
            "load_after": load(), "writes": len(d), "p50_ms": d[len(d) // 2],
            "p99_ms": d[int(len(d) * 0.99)], "max_ms": d[-1],
            "over_10ms": sum(x > 10 for x in d), "over_90ms": sum(x > 90 for x in d)}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--bench-seconds", type=int, default=30)
    ap.add_argument("--skip-bench", action="store_true")
    ap.add_argument("--skip-sim", action="store_true")
    ap.add_argument("--hogs", type=int, default=2,
                    help="busy loops (nice 0) beside a second serial session; 0: no such run")
    ap.add_argument("--pty-seconds", type=int, default=30,
                    help="length of the pty delivery measurement; 0 skips it")
    ap.add_argument("--out")
    a = ap.parse_args()
    r = {"date": time.strftime("%Y-%m-%d %H:%M"), "commit": commit(a.out),
         "command": command("docs/measure-serial.py"),
         "serial_session": serial_session(a.seconds)}
    if not a.skip_sim:
        r["in_process_metrics"] = sim_session(a.seconds)
        m, s = r["serial_session"]["metrics"], r["in_process_metrics"]
        if r["serial_session"]["status"] == "completed":
            r["rmse_serial_minus_in_process_deg"] = {
                j: m[j]["rmse_deg"] - s[j]["rmse_deg"] for j in ("FE", "AA")}
    if not a.skip_bench:
        r["bench_serial"] = bench_serial(a.bench_seconds)
    if a.hogs:
        r[f"serial_session_with_{a.hogs}_busy_loops"] = with_busy_loops(
            a.hogs, [sys.executable, "-c", "'while True: pass'"], serial_session, a.seconds)
    if a.pty_seconds:
        r["pty_delivery"] = pty_delivery(a.pty_seconds)
    report(r, a.out)


if __name__ == "__main__":
    sys.exit(main())
