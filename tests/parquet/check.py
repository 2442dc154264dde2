#!/usr/bin/env python3
"""Issue 15: researchers read a session's samples with pandas and polars. Starts `carpal serve`
(virtual clock, a temporary SQLite file), runs a 4-second session, downloads its samples.csv and
samples.parquet, and checks that polars and pandas (with pyarrow) open the Parquet file and read
the same table as from the CSV, value for value: the same columns in the same order, `k` as
int64 and the rest float64, one row per stored sample, the CSV's comment as the file's `carpal`
metadata. Usage: check.py path/to/carpal (tests/parquet/run.sh makes its venv)."""
import io, json, os, subprocess, sys, tempfile, time, urllib.error, urllib.request

import pandas as pd
import polars as pl
import pyarrow.parquet as pq

carpal = sys.argv[1]
work = tempfile.mkdtemp()
env = dict(os.environ, CARPAL_ADMIN_PASSWORD="parquet-admin-1", RUST_LOG="warn")
server = subprocess.Popen(
    [carpal, "serve", "--bind", "127.0.0.1:0", "--clock", "virtual", "--db",
     os.path.join(work, "carpal.db")], stdout=subprocess.PIPE, env=env, text=True)
base = None
for line in server.stdout:
    if line.startswith("listening on "):
        base = line.split()[-1] + "/api/v1"
        break
assert base, "the server printed no address"


def call(method, path, token=None, body=None, raw=False):
    req = urllib.request.Request(base + path, method=method,
                                 data=json.dumps(body).encode() if body is not None else None)
    req.add_header("Content-Type", "application/json")
    if token:
        req.add_header("Authorization", "Bearer " + token)
    try:
        with urllib.request.urlopen(req, timeout=60) as r:
            data = r.read()
            return r.status, dict(r.headers), data if raw else json.loads(data or b"null")
    except urllib.error.HTTPError as e:
        return e.code, dict(e.headers), json.loads(e.read() or b"null")


try:
    _, _, r = call("POST", "/auth/login", body={"username": "admin", "password": "parquet-admin-1"})
    t = r["token"]
    _, _, p = call("POST", "/patients", t, {"code": "PQ-1", "notes": "", "limits": {
        "theta_max_deg": {"FE": 30, "AA": 20, "PS": 40},
        "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}})
    _, _, s = call("POST", "/sessions", t, {
        "patient_id": p["id"], "trajectory": "group1", "controller": "dlfnn-ntsmc",
        "duration_s": 4.0, "bounds": {"target": "error",
                                      "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5},
                                      "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}})
    sid = s["id"]
    code, _, _ = call("POST", f"/sessions/{sid}/start", t)
    assert code == 200, code
    t0 = time.time()
    while True:
        _, _, s = call("GET", f"/sessions/{sid}", t)
        if s["status"] != "running":
            break
        assert time.time() - t0 < 60, s
        time.sleep(0.05)
    assert s["status"] == "completed", s

    code, h, csv = call("GET", f"/sessions/{sid}/samples.csv", t, raw=True)
    assert code == 200, code
    code, h, parquet = call("GET", f"/sessions/{sid}/samples.parquet", t, raw=True)
    assert code == 200, (code, parquet)
    assert h["content-type"] == "application/vnd.apache.parquet", h
    date = s["started_at"][:10]
    want = f'attachment; filename="PQ-1_{date}_session-{sid}.parquet"'
    assert h["content-disposition"] == want, h

    # The CSV's types said (a channel that stays 0 prints as "0", which a reader takes for an
    # integer column): k an integer, the rest floats, as the Parquet file types them.
    header = csv.split(b"\n", 2)[1].decode().split(",")
    from_csv = pl.read_csv(io.BytesIO(csv), comment_prefix="#", schema_overrides={
        c: pl.Int64 if c == "k" else pl.Float64 for c in header})
    df = pl.read_parquet(io.BytesIO(parquet))
    assert df.columns == from_csv.columns, (df.columns, from_csv.columns)
    assert df.height == s["samples"] == from_csv.height, (df.height, s["samples"])
    assert df.schema["k"] == pl.Int64 and all(
        df.schema[c] == pl.Float64 for c in df.columns[1:]), df.schema
    # Value for value (the CSV prints each f64 so that it reads back to the same bits).
    assert df.equals(from_csv), "polars: the Parquet table differs from the CSV's"

    pdf = pd.read_parquet(io.BytesIO(parquet))
    pcsv = pd.read_csv(io.BytesIO(csv), comment="#",
                       dtype={c: "int64" if c == "k" else "float64" for c in header})
    assert list(pdf.columns) == list(pcsv.columns)
    assert str(pdf["k"].dtype) == "int64" and (pdf.dtypes.iloc[1:] == "float64").all()
    assert pdf.equals(pcsv), "pandas: the Parquet table differs from the CSV's"

    meta = pq.read_metadata(io.BytesIO(parquet)).metadata
    comment = csv.split(b"\n", 1)[0].decode()
    assert meta[b"carpal"].decode() == comment.removeprefix("# "), (meta, comment)

    # Not signed in, and an unknown session: problems, not files.
    code, _, _ = call("GET", f"/sessions/{sid}/samples.parquet")
    assert code == 401, code
    code, _, body = call("GET", "/sessions/99999/samples.parquet", t)
    assert code == 404 and body["status"] == 404, (code, body)
    print(f"parquet: {df.height} rows x {df.width} columns, {len(parquet)} bytes "
          f"({len(csv)} of CSV); polars {pl.__version__} and pandas {pd.__version__} "
          f"read what the CSV holds")
finally:
    server.terminate()
    server.wait(timeout=30)
