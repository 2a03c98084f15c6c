#!/bin/sh
# SPDX-License-Identifier: Apache-2.0
# Installs the dependencies, builds mlid (Release), runs the whole test suite (unit
# tests, reference cases, examples), then installs mlid into a scratch prefix and
# builds and runs examples/consumer against it with find_package(mlid).
#
# Run from the repository root, as root on a fresh Debian 12 machine:
#   sh scripts/check.sh
# Environment: MLID_REQUIRE_REFERENCE_DATA=1 turns a missing ../shared/data/real into a
# failure instead of skipped tests (CI sets it); MLID_WERROR=1 makes every compiler warning
# an error (CI sets it); BUILD_DIR (default build); JOBS.
set -eu
cd "$(dirname "$0")/.."
BUILD_DIR=${BUILD_DIR:-build}
JOBS=${JOBS:-$(nproc)}
REQUIRE=OFF
if [ "${MLID_REQUIRE_REFERENCE_DATA:-0}" = "1" ]; then REQUIRE=ON; fi
WERROR=OFF
if [ "${MLID_WERROR:-0}" = "1" ]; then WERROR=ON; fi

sh scripts/install-deps.sh
cmake -S . -B "$BUILD_DIR" -DCMAKE_BUILD_TYPE=Release -DMLID_REQUIRE_REFERENCE_DATA=$REQUIRE \
      -DMLID_WERROR=$WERROR
cmake --build "$BUILD_DIR" -j "$JOBS"
ctest --test-dir "$BUILD_DIR" --output-on-failure -j "$JOBS"

# The installed package works for a consumer project.
PREFIX="$(pwd)/$BUILD_DIR/install-check"
rm -rf "$PREFIX" "$BUILD_DIR/consumer"
cmake --install "$BUILD_DIR" --prefix "$PREFIX" > /dev/null
cmake -S examples/consumer -B "$BUILD_DIR/consumer" -DCMAKE_BUILD_TYPE=Release \
      -DCMAKE_PREFIX_PATH="$PREFIX"
cmake --build "$BUILD_DIR/consumer" -j "$JOBS"
"$BUILD_DIR/consumer/consumer" examples/hfb320/hfb320_3211.csv > "$BUILD_DIR/consumer/run.log"
tail -n 3 "$BUILD_DIR/consumer/run.log"
# The installed Python module, when it was built (docs/python.md).
PY_PACKAGE=$(find "$PREFIX" -path '*dist-packages/mlid/__init__.py' | head -n 1)
if [ -n "$PY_PACKAGE" ]; then
  PYTHONPATH="$(dirname "$(dirname "$PY_PACKAGE")")" /usr/bin/python3 -c \
    "import mlid; print('installed mlid', mlid.__version__, mlid.estimate('examples/hfb320/estimate.toml'))"
fi
echo "check: all tests passed and the installed package builds a consumer"
