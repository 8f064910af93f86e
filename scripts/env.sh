# Sourced by the README commands: creates or reuses the git-ignored virtualenv .venv.
set -euo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$REPO/.venv"
STAMP="$VENV/.sportreg-requirements.sha"
WANT="$(cat "$REPO/requirements.txt" "$REPO/requirements-test.txt" | sha256sum | cut -d' ' -f1)"
if [ ! -x "$VENV/bin/python" ] || [ "$(cat "$STAMP" 2>/dev/null)" != "$WANT" ]; then
    echo "[sportreg] setting up $VENV (bpy is ~375 MB, first time only)"
    python3 -m venv "$VENV"
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -r "$REPO/requirements-test.txt"
    echo "$WANT" > "$STAMP"
fi
PY="$VENV/bin/python"
# Keep Blender from writing to ~/.config/blender.
export BLENDER_USER_RESOURCES="${BLENDER_USER_RESOURCES:-$(mktemp -d /tmp/sportreg-blender-user.XXXXXX)}"
