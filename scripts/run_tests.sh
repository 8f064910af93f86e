#!/usr/bin/env bash
# README command 2: set up if needed, then run the test suite (extra arguments go to pytest).
source "$(dirname "${BASH_SOURCE[0]}")/env.sh"
cd "$REPO"
exec "$PY" -m pytest -q tests "$@"
