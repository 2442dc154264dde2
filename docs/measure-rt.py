#!/usr/bin/env python3
"""The control loop's wake-up latency beside tokio's (docs/realtime.md, `carpal bench rt`), as
JSON: docs/rt-figures.json is this script's output, unedited.

    python3 docs/measure-rt.py [--seconds 60] [--busy-seconds 30] [--out docs/rt-figures.json]

1. `carpal bench rt --seconds N --json` on the machine as it is: "idle" only if nothing else
   runs, which the load average recorded with it says.
2. The same for M s with both cores busy: two `carpal compare --group 1` loops beside it.

The load averages before and after each part, the hypervisor's steal time during it, the commit
and the command with the whole. Needs a release build (`cargo build --release`).
"""

import argparse
import json
import subprocess
import sys
import time

from measure_common import CARPAL, report  # beside this script
from measure_host import command, commit, load, steal_ms, with_busy_loops


def bench(seconds):
    load0, steal0 = load(), steal_ms()
    out = subprocess.run([CARPAL, "bench", "rt", "--seconds", str(seconds), "--json"],
                         check=True, capture_output=True, text=True).stdout
    r = json.loads(out)
    r["load_before"], r["load_after"], r["steal_ms"] = load0, load(), steal_ms() - steal0
    return r


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=int, default=60)
    ap.add_argument("--busy-seconds", type=int, default=30, help="0 skips the busy run")
    ap.add_argument("--out")
    a = ap.parse_args()
    r = {"date": time.strftime("%Y-%m-%d %H:%M"), "commit": commit(a.out),
         "command": command("docs/measure-rt.py"), "as_it_is": bench(a.seconds)}
    if a.busy_seconds:
        r["both_cores_busy"] = with_busy_loops(2, [CARPAL, "compare", "--group", "1"],
                                               bench, a.busy_seconds)
        r["both_cores_busy"]["busy_loops"] = "2 x carpal compare --group 1, over and over"
    report(r, a.out)


if __name__ == "__main__":
    sys.exit(main())
