"""What docs/measure-serial.py and docs/measure-rt.py record beside each figure: the load, the
hypervisor's steal time, the commit measured, and busy loops to load the machine on purpose."""

import os
import subprocess
import sys

from measure_common import ROOT  # beside this script


def load():
    """The load averages (1, 5, 15 min) as one string."""
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def steal_ms():
    """CPU time the hypervisor gave to others, all vCPUs (ms, from /proc/stat)."""
    with open("/proc/stat") as f:
        cpu = f.readline().split()
    return int(cpu[8]) * 1000 // os.sysconf("SC_CLK_TCK")


def commit(out=None):
    """The checked-out commit, `+dirty` when tracked files other than `out` (the file the
    figures go to, rewritten by the run before) have changes."""
    git = ["git", "-C", ROOT]
    head = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True).stdout.strip()
    changed = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no"],
                             capture_output=True, text=True).stdout.split("\n")
    mine = out and os.path.relpath(os.path.abspath(out), ROOT)
    dirty = [c for c in changed if c.strip() and c[3:] != mine]
    return head + ("+dirty" if dirty else "")


def command(script):
    """How this run was started, to be repeated."""
    return " ".join(["python3", script] + sys.argv[1:])


def with_busy_loops(n, argv, f, *args):
    """f(*args) with `n` copies of the command `argv` running over and over beside it."""
    loop = f"while true; do {' '.join(argv)} >/dev/null; done"
    busy = [subprocess.Popen(["bash", "-c", loop], start_new_session=True) for _ in range(n)]
    try:
        return f(*args)
    finally:
        for b in busy:
            os.killpg(b.pid, 9)
            b.wait()
