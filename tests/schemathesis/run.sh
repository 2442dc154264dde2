#!/usr/bin/env bash
# schemathesis against the OpenAPI document, once per role (issue 11, defect 9): for each of
# admin, therapist, scheduler and researcher a fresh `carpal serve --clock virtual` on a
# temporary database, a user of that role, and a bounded run of every check schemathesis has
# (schemathesis.toml beside this file); then POST /auth/login on a server of its own. Fails
# unless every run reports 0 failures and 0 errors. docs/api.md, "The contract".
#
# Needs python3 (with venv) and PyPI: schemathesis, pinned below, is installed into
# target/schemathesis-venv on first use. About 1,550 test cases per role; all five runs took
# 75 s on 2 cores at load average 5 (other builds running), 4.5 min at load 11.
#   ST_EXAMPLES  test cases per operation and phase (default 5)
#   ST_SEED      schemathesis seed (default 1; any number explores other cases)
#   ST_ROLES     the roles to run (default "admin therapist scheduler researcher")
#   CARPAL_BIN   the server binary (default: cargo build, target/debug/carpal)
#   CARPAL_TEST_POSTGRES  a PostgreSQL URL (tests/postgres/cluster.sh): each server gets a
#                fresh database there (created with psql) instead of a SQLite file
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
ST_VERSION=4.32.5
VENV=$ROOT/target/schemathesis-venv
export ST_EXAMPLES=${ST_EXAMPLES:-5} ST_SEED=${ST_SEED:-1}
ROLES=${ST_ROLES:-admin therapist scheduler researcher}

if ! "$VENV/bin/st" --version 2>/dev/null | grep -qF "$ST_VERSION"; then
    echo "== installing schemathesis $ST_VERSION into $VENV"
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "schemathesis==$ST_VERSION"
fi
if [ -z "${CARPAL_BIN:-}" ]; then
    cargo build --quiet --locked -p carpal-server --bin carpal
    CARPAL_BIN=$ROOT/target/debug/carpal
fi

# Under target/, not /tmp: the machine's other users may clean /tmp while this runs.
mkdir -p "$ROOT/target"
WORK=$(mktemp -d "$ROOT/target/schemathesis-run.XXXXXX")
SERVER_PID=
stop_server() {
    if [ -n "$SERVER_PID" ]; then
        kill "$SERVER_PID" 2>/dev/null || true
        wait "$SERVER_PID" 2>/dev/null || true
        SERVER_PID=
    fi
}
trap 'stop_server; rm -rf "$WORK"' EXIT

# POST JSON as the admin: api PATH BODY
api() {
    python3 - "$BASE/api/v1$1" "$2" "${ADMIN_TOKEN:-}" <<'PY'
import json, sys, urllib.request
url, body, token = sys.argv[1], sys.argv[2].encode(), sys.argv[3]
req = urllib.request.Request(url, data=body, method="POST",
                             headers={"Content-Type": "application/json"})
if token:
    req.add_header("Authorization", f"Bearer {token}")
print(json.load(urllib.request.urlopen(req)).get("token", ""))
PY
}

ADMIN_PW=schemathesis-admin-1
# Start `carpal serve` on a fresh database in $dir (or on PostgreSQL); sets BASE and SERVER_PID.
start_server() {
    local db=$dir/carpal.db
    if [ -n "${CARPAL_TEST_POSTGRES:-}" ]; then
        local name
        name=st_$(basename "$dir")_$$_$RANDOM
        psql -q -X -v ON_ERROR_STOP=1 "$CARPAL_TEST_POSTGRES" -c "CREATE DATABASE $name"
        # The same URL with its database replaced: scheme://authority/NAME?query.
        db=$(python3 -c 'import sys, urllib.parse as u; p = u.urlsplit(sys.argv[1]); print(u.urlunsplit(p._replace(path="/" + sys.argv[2])))' "$CARPAL_TEST_POSTGRES" "$name")
    fi
    # The login limit is raised: the run logs in again after every 401 it causes.
    CARPAL_ADMIN_PASSWORD=$ADMIN_PW CARPAL_LOGINS_PER_MINUTE=100000 RUST_LOG=error \
        "$CARPAL_BIN" serve --bind 127.0.0.1:0 --clock virtual --db "$db" \
        >"$dir/server.out" 2>"$dir/server.err" &
    SERVER_PID=$!
    BASE=
    for _ in $(seq 100); do
        BASE=$(sed -n 's/^listening on //p' "$dir/server.out")
        [ -n "$BASE" ] && break
        kill -0 "$SERVER_PID" 2>/dev/null || break
        sleep 0.1
    done
    if [ -z "$BASE" ]; then
        echo "carpal serve did not start:" >&2
        cat "$dir/server.err" >&2
        exit 1
    fi
}

# Run schemathesis against $BASE with extra arguments; records a failure as $1.
run_st() {
    local name=$1
    shift
    set +e
    local rc try
    # A crash of the fuzzer itself (killed by a signal: CPython 3.11 segfaulted once in CI, the
    # server's log clean) is run again, once; failures it reports never are.
    for try in 1 2; do
        # From $dir: schemathesis keeps a cache (.schemathesis/) in its working directory.
        (cd "$dir" && "$VENV/bin/st" --no-color \
            --config-file "$ROOT/tests/schemathesis/schemathesis.toml" run \
            "$BASE/api/v1/openapi.json" --url "$BASE/api/v1" \
            --seed "$ST_SEED" --max-examples "$ST_EXAMPLES" \
            --report junit --report-junit-path "$dir/junit.xml" "$@") 2>&1 | tee "$dir/st.out"
        rc=${PIPESTATUS[0]}
        if [ "$rc" -lt 128 ] || [ "$try" = 2 ]; then
            break
        fi
        echo "schemathesis itself ended on signal $((rc - 128)) (as $name): running it again, once" >&2
    done
    set -e
    stop_server
    if [ "$rc" -ne 0 ]; then
        failed+=("$name")
        mkdir -p target/schemathesis
        rm -rf "target/schemathesis/$name"
        cp -r "$dir" "target/schemathesis/$name"
    fi
}

failed=()
for role in $ROLES; do
    dir=$WORK/$role
    mkdir -p "$dir"
    start_server
    ADMIN_TOKEN=
    ADMIN_TOKEN=$(api /auth/login "{\"username\": \"admin\", \"password\": \"$ADMIN_PW\"}")
    # The run's own user; for admin a second admin, so the first one stays as it was.
    export ST_USER="st-$role" ST_PASSWORD="st-$role-password"
    api /users "{\"username\": \"$ST_USER\", \"password\": \"$ST_PASSWORD\", \"role\": \"$role\"}" >/dev/null
    # Something to find: a patient and a scheduled session.
    api /patients '{"code": "P-001", "notes": "seed", "limits": {"theta_max_deg": {"FE": 30, "AA": 20, "PS": 40}, "theta_v_max_deg_s": {"FE": 60, "AA": 60, "PS": 60}}}' >/dev/null
    api /sessions '{"patient_id": 1, "trajectory": "group1", "controller": "pid", "duration_s": 10, "bounds": {"target": "error", "theta_max_deg": {"FE": 5, "AA": 5, "PS": 5}, "theta_v_max_deg_s": {"FE": 10, "AA": 10, "PS": 10}}}' >/dev/null
    echo "== schemathesis as $role ($ST_USER; $ST_EXAMPLES examples, seed $ST_SEED)"
    # POST /auth/login has a pass of its own (below): its failed logins from this address
    # would trip the login limit, and the run's own logins with it.
    run_st "$role" --exclude-path /auth/login
done

# POST /auth/login, without a token, on a server of its own: wrong logins get 401, then 429.
dir=$WORK/login
mkdir -p "$dir"
start_server
export ST_USER=admin ST_PASSWORD=$ADMIN_PW
echo "== schemathesis on POST /auth/login ($ST_EXAMPLES examples, seed $ST_SEED)"
# No stateful phase: one operation has no links to follow.
run_st login --include-path /auth/login --phases examples,coverage,fuzzing

if [ ${#failed[@]} -gt 0 ]; then
    echo "schemathesis: failures as ${failed[*]} (output in target/schemathesis/)" >&2
    exit 1
fi
echo "schemathesis: 0 failures and 0 errors as each of: $ROLES, and on POST /auth/login"
