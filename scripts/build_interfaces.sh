#!/usr/bin/env bash
# Build the ROS 2 interface packages in ros_ws/interfaces/ (today: tf2_msgs, for TFMessage;
# there is no tf2_msgs wheel) from their .msg files and install them into a venv prefix, with
# the rosidl / ament_cmake wheels from requirements.txt. Called by ./setup.sh.
#
#   scripts/build_interfaces.sh [VENV]      # default: .venv
#
# Idempotent: a package whose sources (and the interpreter) have not changed since its last
# install is skipped in well under a second. Needs cmake and a C/C++ compiler (g++).
# Exit code 1 with the tail of the build log when a build fails.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."
VENV="${1:-${VENV:-.venv}}"
PY="$VENV/bin/python"
die() { echo "build_interfaces.sh: error: $*" >&2; exit 1; }

[[ -x "$PY" ]] || die "$PY not found; run ./setup.sh first"
PREFIX="$(cd "$VENV" && pwd)"
PY="$PREFIX/bin/python"
command -v cmake >/dev/null 2>&1 || die "cmake not found; install it (Debian/Ubuntu: apt-get install cmake g++)"
command -v c++ >/dev/null 2>&1 || command -v g++ >/dev/null 2>&1 \
    || die "no C++ compiler (c++/g++) found; install one (Debian/Ubuntu: apt-get install g++)"

for src in ros_ws/interfaces/*/; do
    src="${src%/}"
    pkg="$(basename "$src")"
    [[ -f "$src/package.xml" ]] || continue
    stamp_file="$PREFIX/share/$pkg/escort_build_stamp"
    stamp="$( (cd "$src" && find . -type f -print0 | sort -z | xargs -0 sha256sum; "$PY" -VV) | sha256sum | cut -d' ' -f1)"
    if [[ -f "$stamp_file" && "$(cat "$stamp_file")" == "$stamp" ]] \
        && "$PY" -c "import $pkg.msg" >/dev/null 2>&1; then
        echo "  $pkg: up to date"
        continue
    fi
    t0=$SECONDS
    work="$(mktemp -d "${TMPDIR:-/tmp}/escort-build-$pkg.XXXXXX")"
    log="$work/build.log"
    ok=1
    {
        AMENT_PREFIX_PATH="$PREFIX" CMAKE_PREFIX_PATH="$PREFIX" \
            cmake -S "$src" -B "$work/build" -DCMAKE_INSTALL_PREFIX="$PREFIX" \
            -DCMAKE_BUILD_TYPE=Release -DBUILD_TESTING=OFF -DPython3_EXECUTABLE="$PREFIX/bin/python" \
        && AMENT_PREFIX_PATH="$PREFIX" cmake --build "$work/build" -j "$(nproc 2>/dev/null || echo 2)" \
        && cmake --install "$work/build"
    } >"$log" 2>&1 || ok=0
    if [[ $ok -eq 0 ]] || ! "$PY" -c "import $pkg.msg" >>"$log" 2>&1; then
        mkdir -p build
        cp "$log" "build/$pkg-build.log"
        rm -rf "$work"
        tail -n 25 "build/$pkg-build.log" >&2
        die "building the ROS interface package $pkg from $src failed (full log: build/$pkg-build.log)"
    fi
    rm -rf "$work"
    echo "$stamp" >"$stamp_file"
    echo "  $pkg: built and installed into $PREFIX in $((SECONDS - t0)) s"
done
