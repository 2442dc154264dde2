"""What the docs/measure-*.py scripts share: the release binary; a `carpal serve` on port 0
signed in as admin, with a small JSON client; and a node of several on one database, with
kept-alive connections."""

import http.client
import json
import os
import statistics
import subprocess
import threading
import urllib.parse
import urllib.request

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CARPAL = os.path.join(ROOT, "target", "release", "carpal")
PASSWORD = "measure-password-1"


class Server:
    """`carpal serve --bind 127.0.0.1:0 --db DB [extra…]`, signed in as admin."""

    def __init__(self, db, *extra):
        env = dict(os.environ, CARPAL_ADMIN_PASSWORD=PASSWORD, RUST_LOG="warn")
        args = [CARPAL, "serve", "--bind", "127.0.0.1:0", "--db", db, *extra]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env)
        for line in self.proc.stdout:
            if line.startswith("listening on "):
                self.base = line.split()[-1] + "/api/v1"
                break
        threading.Thread(target=lambda: [None for _ in self.proc.stdout], daemon=True).start()
        self.token = None
        self.token = self.call("POST", "/auth/login",
                               {"username": "admin", "password": PASSWORD})["token"]

    def call(self, method, path, body=None):
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        if data is not None:
            req.add_header("Content-Type", "application/json")
        if self.token:
            req.add_header("Authorization", "Bearer " + self.token)
        with urllib.request.urlopen(req, timeout=30) as r:
            text = r.read()
            return json.loads(text) if text else None

    def rss_mib(self):
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024
        return float("nan")

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=30)


class Node:
    """`carpal serve` on the wall clock driving `robot` on `db` (a PostgreSQL URL that other
    nodes share), signed in as admin. `call` uses one kept-alive connection, as a dashboard
    does; `client()` opens another (one per thread)."""

    def __init__(self, binary, db, robot):
        env = dict(os.environ, CARPAL_ADMIN_PASSWORD=PASSWORD, RUST_LOG="warn")
        args = [binary, "serve", "--bind", "127.0.0.1:0", "--db", db, "--clock", "wall",
                "--robot", robot]
        self.robot = robot
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True, env=env)
        for line in self.proc.stdout:
            if line.startswith("listening on "):
                u = urllib.parse.urlparse(line.split()[-1])
                self.host, self.port = u.hostname, u.port
                break
        threading.Thread(target=lambda: [None for _ in self.proc.stdout], daemon=True).start()
        self.token = None
        self._client = self.client()
        self.token = self.call("POST", "/auth/login",
                               {"username": "admin", "password": PASSWORD})["token"]

    def client(self):
        return Client(self)

    def call(self, method, path, body=None, raw=False):
        return self._client.call(method, path, body, raw)

    def stop(self):
        self.proc.terminate()
        self.proc.wait(timeout=60)


class Client:
    """One kept-alive connection to a node, as the node's admin."""

    def __init__(self, node):
        self.node = node
        self.conn = http.client.HTTPConnection(node.host, node.port, timeout=60)

    def call(self, method, path, body=None, raw=False):
        headers = {}
        data = None
        if body is not None:
            data = json.dumps(body)
            headers["Content-Type"] = "application/json"
        if self.node.token:
            headers["Authorization"] = "Bearer " + self.node.token
        self.conn.request(method, "/api/v1" + path, body=data, headers=headers)
        r = self.conn.getresponse()
        text = r.read()
        if r.status >= 300:
            raise RuntimeError(f"{self.node.robot}: {method} {path}: {r.status} {text[:300]!r}")
        if raw:
            return text
        return json.loads(text) if text else None


def stats(xs):
    """n, p50, p99, max and mean of a list of milliseconds."""
    if not xs:
        return {"n": 0}
    xs = sorted(xs)
    q = lambda p: xs[min(len(xs) - 1, int(round(p * (len(xs) - 1))))]  # noqa: E731
    return {"n": len(xs), "p50_ms": round(q(0.5), 3), "p90_ms": round(q(0.9), 3),
            "p99_ms": round(q(0.99), 3), "max_ms": round(xs[-1], 3),
            "mean_ms": round(statistics.fmean(xs), 3)}


def report(result, out=None):
    """Print the figures as JSON, and write them to `out` too if given."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")
