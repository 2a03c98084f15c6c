#!/bin/sh
# SPDX-License-Identifier: Apache-2.0
# Installs every Debian 12 package mlid needs to build, test and benchmark. Run as root.
# libjs-dygraphs: the charting library embedded into HTML reports (docs/report.md);
# chromium: the headless browser the report tests render them in. pybind11 and NumPy: the
# Python module (docs/python.md), pytest and matplotlib its tests and example. OpenMPI:
# batch jobs across machines (mpirun -np N mlid aerodb|montecarlo, docs/performance.md).
# python3-scipy: its loadmat reads the .mat result back in the Python tests; octave: runs
# examples/octave/read_result.m on it in CTest (67 MB download, --no-install-recommends).
# zlib1g-dev: zlib's header for the .mat reader's compressed (v7) variables; libz is opened
# on first use (src/io/mat_file.cc), and linked only into mat_reader_test.
set -eu
PACKAGES="build-essential cmake pkg-config git ca-certificates
  libeigen3-dev libceres-dev libnlopt-cxx-dev libsuitesparse-dev libmatio-dev zlib1g-dev
  libgtest-dev libgmock-dev libbenchmark-dev
  libtoml11-dev nlohmann-json3-dev libcli11-dev
  libxml2-dev libxml2-utils
  libjs-dygraphs chromium
  pybind11-dev python3-dev python3-numpy python3-pytest python3-matplotlib
  python3-scipy octave
  libopenmpi-dev openmpi-bin"
missing=""
for p in $PACKAGES; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
done
if [ -n "$missing" ]; then
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq || echo "install-deps: apt-get update failed; trying the cached package lists" >&2
  # shellcheck disable=SC2086
  apt-get install -y -qq --no-install-recommends $missing
fi
echo "install-deps: all packages present"
