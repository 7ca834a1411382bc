#!/usr/bin/env bash
# Set up (or reuse) the project's virtual environment in .venv, then run one job:
#   ./run.sh main    the main job: two of the paper's tables reproduced side by side (planegeom reproduce)
#   ./run.sh test    the whole test suite
#   ./run.sh setup   set-up only
# Safe to run any number of times: set-up is skipped when nothing it depends on changed.
set -euo pipefail
cd "$(dirname "$0")"

PYTHON=${PYTHON:-python3.11}
VENV=.venv

die() { echo "run.sh: error: $*" >&2; exit 1; }

have_libusb() {
    # grep without -q reads all of ldconfig's output, so ldconfig never dies of SIGPIPE under pipefail.
    ldconfig -p 2>/dev/null | grep -F 'libusb-1.0.so.0' >/dev/null
}

ensure_libusb() {
    # Open3D's wheel links against libusb-1.0 (Debian package libusb-1.0-0).
    have_libusb && return
    echo "run.sh: installing the system library libusb-1.0-0 (needed by Open3D)"
    command -v apt-get >/dev/null 2>&1 \
        || die "libusb-1.0-0 is missing and apt-get is not available; install libusb-1.0 with your system's package manager"
    local sudo=""
    if [ "$(id -u)" != 0 ]; then
        command -v sudo >/dev/null 2>&1 \
            || die "libusb-1.0-0 is missing; run as root or install it first: apt-get install libusb-1.0-0"
        sudo="sudo"
    fi
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 \
        || { $sudo apt-get update -qq >/dev/null 2>&1 && $sudo apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1; } \
        || die "could not install libusb-1.0-0 with apt-get; install it by hand: apt-get install libusb-1.0-0"
    have_libusb || die "libusb-1.0-0 was installed but libusb-1.0.so.0 is still not found by the dynamic linker"
}

free_mib() { df -Pm "$1" 2>/dev/null | awk 'NR == 2 {print $4}'; }
device_of() { df -P "$1" 2>/dev/null | awk 'NR == 2 {print $1}'; }

warn_if_short_of_disk() {
    # A full disk shows up later as unrelated-looking test failures (a checkpoint that cannot be
    # written, tmp_path errors), so say it up front. The environment takes about 2.3 GB, and one
    # test run writes about 1.3 GB of temporary files.
    local tmp=${TMPDIR:-/tmp} need_env=0 need_tmp=0
    [ -x "$VENV/bin/python" ] || need_env=2500
    [ "$job" = test ] && need_tmp=1500
    if [ "$(device_of .)" = "$(device_of "$tmp")" ]; then
        check_free . $((need_env + need_tmp))
    else
        check_free . "$need_env"
        check_free "$tmp" "$need_tmp"
    fi
}

check_free() {
    local free
    free=$(free_mib "$1")
    if [ -n "$free" ] && [ "$2" -gt 0 ] && [ "$free" -lt "$2" ]; then
        echo "run.sh: warning: only $free MiB free on the disk that holds $1; this job needs about $2 MiB" >&2
    fi
    return 0
}

pip_install() {
    # pip, without the noise of local index locations that do not exist on this machine.
    local log status=0
    log=$(mktemp)
    "$VENV/bin/python" -m pip install -q --disable-pip-version-check "$@" >"$log" 2>&1 || status=$?
    grep -v "is ignored: it is neither a file nor a directory" "$log" >&2 || true
    rm -f "$log"
    [ "$status" = 0 ] || die "pip install $* failed (exit $status)"
}

ensure_venv() {
    command -v "$PYTHON" >/dev/null 2>&1 || die "$PYTHON not found; this project needs Python 3.11"
    if [ ! -x "$VENV/bin/python" ]; then
        echo "run.sh: creating the virtual environment $VENV"
        "$PYTHON" -m venv "$VENV" || die "could not create $VENV (on Debian: apt-get install python3-venv)"
    fi
    # Reinstall only when the package metadata changed.
    local stamp="$VENV/.planegeom-setup-stamp"
    local want
    want=$(cat setup.cfg pyproject.toml run.sh | sha256sum | cut -d' ' -f1)
    if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
        return
    fi
    echo "run.sh: installing planegeom and its dependencies into $VENV (a minute or two the first time)"
    pip_install --upgrade pip setuptools wheel
    # torch is pinned to the CPU build; an unpinned torch would pull a multi-GB CUDA build.
    pip_install "torch==2.13.0" -e ".[all]"
    "$VENV/bin/python" - <<'PY' || die "the installed environment is incomplete (see the error above)"
import importlib
for name in ("numpy", "scipy", "cv2", "nlopt", "numba", "torch", "open3d", "threadpoolctl", "pytest", "hypothesis",
             "planegeom"):
    importlib.import_module(name)
import torch
assert torch.__version__.startswith("2.13.0"), torch.__version__
PY
    echo "$want" > "$stamp"
}

job=${1:-}
case "$job" in
    main|test|setup) shift ;;
    *) die "usage: ./run.sh main|test|setup [extra arguments] (got '${job}')" ;;
esac

warn_if_short_of_disk
ensure_libusb
ensure_venv

case "$job" in
    setup) ;;
    main) exec "$VENV/bin/planegeom" reproduce plane_noise_ab cam_pose_ab_traditional --family mp3d --workers 2 --plot "$@" ;;
    test) exec "$VENV/bin/python" -m pytest "$@" ;;
esac
