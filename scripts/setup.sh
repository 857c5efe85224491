#!/usr/bin/env bash
# Installs everything rslos3d needs on a fresh Debian machine, idempotently:
#   - the system library open3d loads (libusb-1.0-0) and Chromium (headless, for the viewer's
#     screenshot and its browser test), through apt-get;
#   - a virtual environment in .venv with the exact versions of requirements.lock;
#   - rslos3d itself, editable;
#   - with RSLOS3D_EXTRAS=ray (scripts/test.sh sets it), the optional Ray engine from requirements-ray.lock.
# Re-running is cheap: the pip step is skipped for every part (base, each extra) whose lock files are unchanged.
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
# One stamp per part installed: the base (requirements.lock, which holds the test tools too, and pyproject.toml) and
# each extra on top of it (its lock and the base's). A run checks only the parts it needs, so a venv holding more
# (the Ray extra scripts/test.sh adds) is up to date for a run that needs less (scripts/demo.sh).
stamps=.venv/.rslos3d-stamps
extras=${RSLOS3D_EXTRAS:-}
parts=(base)
[[ " $extras " == *" ray "* ]] && parts+=(ray)
part_files() {
    case $1 in
        base) echo requirements.lock pyproject.toml ;;
        ray) echo requirements.lock requirements-ray.lock pyproject.toml ;;
    esac
}
part_digest() { sha256sum $(part_files "$1") | sha256sum | cut -d' ' -f1; }
stale=()
for part in "${parts[@]}"; do
    [ "$(cat "$stamps/$part" 2>/dev/null)" == "$(part_digest "$part")" ] || stale+=("$part")
done
pip_install() {  # pip's own exit status (set -e stops the set-up before any stamp is written when it fails)
    .venv/bin/python -m pip install -q --disable-pip-version-check "$@" 2>&1 | { grep -v '^WARNING: Location' || true; }
    return "${PIPESTATUS[0]}"
}
if [ ${#stale[@]} -gt 0 ]; then
    echo "installing Python packages (${stale[*]}; first time: a few minutes)"
    pip_install --upgrade pip || echo "pip itself not upgraded (offline?): going on with $(.venv/bin/python -m pip --version)"
    for part in "${stale[@]}"; do
        case $part in
            base)
                pip_install -r requirements.lock
                # setuptools warns on every editable build that folders named like the package take precedence (they
                # are this checkout): a banner a user cannot act on, silenced in the build backend only.
                PYTHONWARNINGS=ignore pip_install --no-deps -e . ;;
            ray) pip_install -r requirements-ray.lock ;;
        esac
    done
    .venv/bin/python -c 'import open3d, cv2, torch, torchvision, pytorch_kinematics, trimesh, meshcat, pycocotools, rosbags
import pytest, hypothesis, ruff, mypy, rslos3d' || { echo "set-up failed: a package does not import (see above)" >&2; exit 1; }
    if [[ " ${parts[*]} " == *" ray "* ]]; then
        .venv/bin/python -c 'import ray' || { echo "set-up failed: ray does not import (see above)" >&2; exit 1; }
    fi
    mkdir -p "$stamps"
    for part in "${stale[@]}"; do part_digest "$part" > "$stamps/$part"; done
    rm -f .venv/.rslos3d-lock.sha256  # the single stamp of earlier versions
fi
