#!/usr/bin/env bash
# A throwaway PostgreSQL for the tests: `cluster.sh start DIR` makes a cluster in DIR (Debian's
# `postgresql` package, installed with apt-get when missing), listening only on a Unix socket in
# DIR, trust authentication for its one role `carpal`, and prints the URL of its `postgres`
# database; `cluster.sh stop DIR` stops it. As root, the cluster runs as the `postgres` user
# (initdb refuses root). Used by .ci/run; see docs/operations.md.
set -euo pipefail
cmd=${1:?usage: cluster.sh start|stop DIR}
dir=${2:?usage: cluster.sh start|stop DIR}

bin() {
    ls -d /usr/lib/postgresql/*/bin 2>/dev/null | sort -V | tail -n 1
}

as_owner() {
    if [ "$(id -u)" = 0 ]; then
        runuser -u postgres -- "$@"
    else
        "$@"
    fi
}

case "$cmd" in
start)
    if [ -z "$(bin)" ]; then
        echo "PostgreSQL is not installed: installing Debian's postgresql package" >&2
        sudo=""
        [ "$(id -u)" = 0 ] || sudo=sudo
        $sudo apt-get update -qq >&2
        DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq postgresql >&2
    fi
    pg=$(bin)
    mkdir -p "$dir"
    [ "$(id -u)" = 0 ] && chown postgres: "$dir"
    as_owner "$pg/initdb" -D "$dir/data" -U carpal --auth=trust -E UTF8 --locale=C.UTF-8 >"$dir/initdb.log" 2>&1 \
        || { cat "$dir/initdb.log" >&2; exit 1; }
    # No TCP: the socket only. fsync off: a throwaway cluster for tests, nothing to keep.
    as_owner "$pg/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 60 \
        -o "-c listen_addresses='' -k $dir -c max_connections=300 -c fsync=off -c synchronous_commit=off -c full_page_writes=off" \
        start >&2 || { cat "$dir/server.log" >&2; exit 1; }
    echo "postgres://carpal@localhost/postgres?host=$dir"
    ;;
stop)
    pg=$(bin)
    [ -n "$pg" ] && [ -d "$dir/data" ] && as_owner "$pg/pg_ctl" -D "$dir/data" -m immediate -w stop >&2 || true
    ;;
*)
    echo "usage: cluster.sh start|stop DIR" >&2
    exit 2
    ;;
esac
