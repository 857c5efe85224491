#!/usr/bin/env bash
# Installs everything rslos3d needs on a fresh Debian machine, idempotently:
#   - the system library open3d loads (libusb-1.0-0) and Chromium (headless, for the viewer's
#     screenshot and its browser test), through apt-get;
#   - a virtual environment in .venv with the exact versions of requirements.lock;
#   - rslos3d itself, editable;
#   - with RSLOS3D_EXTRAS=ray (scripts/test.sh sets it), the optional Ray engine from requirements-ray.lock.
# Re-running is cheap: the pip step is skipped while requirements.lock is unchanged.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3.11}
command -v "$PYTHON" >/dev/null 2>&1 || PYTHON=python3
if ! "$PYTHON" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))'; then
    echo "rslos3d needs Python 3.11 (torch 2.14.1 wheels); $PYTHON is $("$PYTHON" --version 2>&1)" >&2
    exit 1
fi

apt_install() {
    local sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "$@" >/dev/null
}
system_packages=()
ldconfig -p | grep -q 'libusb-1.0.so.0' || system_packages+=(libusb-1.0-0)
command -v chromium >/dev/null 2>&1 || system_packages+=(chromium)
for extra in "$@"; do system_packages+=("$extra"); done
if [ ${#system_packages[@]} -gt 0 ]; then
    echo "installing system packages: ${system_packages[*]}"
    apt_install "${system_packages[@]}"
fi

if [ ! -x .venv/bin/python ]; then
    "$PYTHON" -m venv .venv
fi
stamp=.venv/.rslos3d-lock.sha256
extras=${RSLOS3D_EXTRAS:-}
locks=(requirements.lock)
[[ " $extras " == *" ray "* ]] && locks+=(requirements-ray.lock)
want=$( (sha256sum "${locks[@]}" pyproject.toml; echo "$extras") | sha256sum | cut -d' ' -f1)
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
    echo "installing Python packages from requirements.lock (first time: a few minutes)"
    .venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip 2>&1 | grep -v '^WARNING: Location' || true
    for lock in "${locks[@]}"; do
        .venv/bin/python -m pip install -q --disable-pip-version-check -r "$lock" 2>&1 | grep -v '^WARNING: Location' || true
    done
    # setuptools warns on every editable build that folders named like the package take precedence (they are
    # this checkout): a banner a user cannot act on, silenced in the build backend only.
    PYTHONWARNINGS=ignore .venv/bin/python -m pip install -q --disable-pip-version-check --no-deps -e . 2>&1 | grep -v '^WARNING: Location' || true
    .venv/bin/python -c 'import open3d, cv2, torch, torchvision, pytorch_kinematics, trimesh, meshcat, pycocotools, rosbags, rslos3d' \
        || { echo "set-up failed: a package does not import (see above)" >&2; exit 1; }
    if [[ " $extras " == *" ray "* ]]; then
        .venv/bin/python -c 'import ray' || { echo "set-up failed: ray does not import (see above)" >&2; exit 1; }
    fi
    echo "$want" > "$stamp"
fi
