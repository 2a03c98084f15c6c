#!/bin/bash
# SPDX-License-Identifier: Apache-2.0
# simulate_records.sh MLID DIR: flies every flight_<cell>.toml in DIR into record_<cell>.csv.
set -euo pipefail
mlid=$1
cd "$2"
for f in flight_*.toml; do
  cell=${f#flight_}
  "$mlid" simulate "$f" --out "record_${cell%.toml}.csv" -q
done
