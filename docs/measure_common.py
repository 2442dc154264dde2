"""What docs/measure-server.py and docs/measure-serial.py share: the release binary, and a
`carpal serve` on port 0 signed in as admin, with a small JSON client."""

import json
import os
import subprocess
import threading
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


def report(result, out=None):
    """Print the figures as JSON, and write them to `out` too if given."""
    text = json.dumps(result, indent=2)
    print(text)
    if out:
        with open(out, "w") as f:
            f.write(text + "\n")
