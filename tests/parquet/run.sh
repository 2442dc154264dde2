#!/usr/bin/env bash
# Issue 15: pandas and polars open a session's samples.parquet and read the same table as its
# CSV (check.py). Needs python3 (with venv) and PyPI: polars, pandas and pyarrow, pinned below,
# are installed into target/parquet-venv on first use (about 530 MB).
#   CARPAL_BIN   the server binary (default: cargo build, target/debug/carpal)
set -euo pipefail
cd "$(dirname "$0")/../.."
ROOT=$PWD
VENV=$ROOT/target/parquet-venv
PINS="polars==2.2.0 pandas==3.1.2 pyarrow==26.0.1"
if ! "$VENV/bin/python" -c 'import polars, pandas, pyarrow' 2>/dev/null \
        || [ "$(cat "$VENV/pins" 2>/dev/null)" != "$PINS" ]; then
    echo "== installing $PINS into $VENV"
    python3 -m venv "$VENV"
    # shellcheck disable=SC2086
    "$VENV/bin/pip" install --quiet --disable-pip-version-check $PINS
    echo "$PINS" >"$VENV/pins"
fi
if [ -z "${CARPAL_BIN:-}" ]; then
    cargo build --quiet --locked -p carpal-server --bin carpal
    CARPAL_BIN=$ROOT/target/debug/carpal
fi
"$VENV/bin/python" tests/parquet/check.py "$CARPAL_BIN"
