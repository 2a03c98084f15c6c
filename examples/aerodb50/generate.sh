#!/bin/bash
# SPDX-License-Identifier: Apache-2.0
#
# A 50-cell aero database for the scaling figures of docs/performance.md and for trying
# `mpirun -np N mlid aerodb`: the Navion of ../aircraft/aerodb over 10 true airspeeds
# (40 … 67 m/s) × 5 altitudes (0 … 2000 m). Every cell's record is flown by `mlid simulate`
# (the 6-DOF model, trimmed at the cell's condition, a seeded 3-2-1-1 on the elevator);
# the cells' case and model files are those of ../aircraft/aerodb with the cell's
# condition (ISA density, thrust lapse, trim speed) written in.
#
#   examples/aerodb50/generate.sh OUT_DIR [MLID]      # writes OUT_DIR/manifest.toml ...
#   mlid aerodb OUT_DIR/manifest.toml --csv db.csv    # or: mpirun -np 4 mlid aerodb ...
set -euo pipefail
out=$1
mlid=${2:-mlid}
here=$(cd "$(dirname "$0")" && pwd)
src=$here/../aircraft/aerodb
mkdir -p "$out/cells"
cp "$here/../aircraft/navion.toml" "$out/navion.toml"
cp "$src/mapping.toml" "$out/cells/mapping.toml"
speeds=(40 43 46 49 52 55 58 61 64 67)
altitudes=(0 500 1000 1500 2000)
manifest=$out/cells/manifest.toml
{
  echo "# 50-cell Navion aero database, written by examples/aerodb50/generate.sh."
  echo "[aerodb]"
  echo "name = \"Navion longitudinal database, 50 cells\""
  echo "mapping = \"mapping.toml\""
  echo
  echo "[[grid]]"
  echo "variable = \"tas_mps\""
  echo "breakpoints = [$(IFS=,; echo "${speeds[*]}" | sed 's/,/.0, /g').0]"
  echo
  echo "[[grid]]"
  echo "variable = \"altitude_m\""
  echo "breakpoints = [$(IFS=,; echo "${altitudes[*]}" | sed 's/,/.0, /g').0]"
} > "$manifest"
seed=200
for i in "${!speeds[@]}"; do
  for j in "${!altitudes[@]}"; do
    v=${speeds[$i]} h=${altitudes[$j]} cell=$(printf '%d%d' "$i" "$j")
    # ISA troposphere density and the engine's lapse (rho/rho0)^0.7 of flight_00.toml.
    rho=$(awk -v h="$h" 'BEGIN { printf "%.7g", 1.225 * (1 - 2.25577e-5 * h) ^ 4.25588 }')
    tmax=$(awk -v r="$rho" 'BEGIN { printf "%.6g", 3000 * (r / 1.225) ^ 0.7 }')
    sed -e "s/^name = \"Navion longitudinal, cell 00\"/name = \"Navion longitudinal, cell $cell\"/" \
        -e "s/^rho = .*/rho = $rho  # ISA density at $h m [kg\/m^3]/" \
        -e "s/^Tmax = .*/Tmax = $tmax  # 3000 N x (rho\/rho0)^0.7 [N]/" \
        -e "s/^V     = { initial = 45.0,/V     = { initial = $v.0,/" \
        "$src/model_00.toml" > "$out/cells/model_$cell.toml"
    sed -e "s/cell 00/cell $cell/; s/model_00/model_$cell/; s/record_00/record_$cell/" \
        "$src/case_00.toml" > "$out/cells/case_$cell.toml"
    sed -e "s/^# Cell 00 .*/# Cell $cell of manifest.toml (examples\/aerodb50\/generate.sh)./" \
        -e "s/^name = .*/name = \"Navion 3-2-1-1 at $v m\/s, $h m\"/" \
        -e "s/^airspeed_mps = .*/airspeed_mps = $v.0/" \
        -e "s/^altitude_m = .*/altitude_m = $h.0/" \
        -e "s/record_00/record_$cell/" -e "s/^seed = .*/seed = $seed/" \
        "$src/flight_00.toml" > "$out/cells/flight_$cell.toml"
    seed=$((seed + 1))
    {
      echo
      echo "[[cells]]"
      echo "condition = { tas_mps = $v.0, altitude_m = $h.0 }"
      echo "case = \"case_$cell.toml\""
    } >> "$manifest"
    (cd "$out/cells" && "$mlid" simulate "flight_$cell.toml" --out "record_$cell.csv" -q)
  done
done
echo "wrote $manifest (50 cells, records flown by $mlid simulate)"
