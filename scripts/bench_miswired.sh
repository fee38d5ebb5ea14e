#!/usr/bin/env bash
# The README's node-by-node graph with the axes' path_setpoint remap left out (a miswired
# table): prints the CPU seconds the evaluator, the trajectory and the tuner spend over 20 s of
# wall time once the tuner's first window goal waits. With --wired the remap is in (the
# README's graph as written, tuning). Run from the repository: bash scripts/bench_miswired.sh
set -euo pipefail
remap=()
if [ "${1:-}" = "--wired" ]; then remap=(-r "path_setpoint:=/miswired/path_setpoint"); fi
cd "$(dirname "${BASH_SOURCE[0]}")/.."
# shellcheck disable=SC1091
source env.sh
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-91}" ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
work=$(mktemp -d)
ns=/miswired
lib=install
pids=()
"$lib/servo_axis_sim/lib/servo_axis_sim/trajectory" --ros-args -r __ns:=$ns --params-file config/table.yaml \
  -p real_time_factor:=0.0 -p samples_per_message:=1000 -p pace_by_demand:=true >"$work/trajectory.log" 2>&1 &
pids+=($!)
for axis in x y; do
  "$lib/servo_axis_sim/lib/servo_axis_sim/axis_sim" --ros-args -r __ns:=$ns/$axis "${remap[@]}" --params-file config/table.yaml \
    -p "axis:='$axis'" >"$work/$axis.log" 2>&1 &
  pids+=($!)
done
"$lib/contour_eval/lib/contour_eval/contour_evaluator" --ros-args -r __ns:=$ns >"$work/evaluator.log" 2>&1 &
pids+=($!)
"$lib/ipso_tuner/lib/ipso_tuner/ipso_tuner" --ros-args -r __ns:=$ns --params-file config/table.yaml \
  -p autostart:=true -p output_dir:="$work/run" >"$work/tuner.log" 2>&1 &
pids+=($!)
cpu() { awk '{printf "%.2f", ($14 + $15) / 100}' "/proc/$1/stat"; }
sleep 20
e0=$(cpu "${pids[3]}"); t0=$(cpu "${pids[0]}"); u0=$(cpu "${pids[4]}")
sleep 20
e1=$(cpu "${pids[3]}"); t1=$(cpu "${pids[0]}"); u1=$(cpu "${pids[4]}")
echo "over 20 s of wall time: evaluator $(echo "$e1 - $e0" | bc) s CPU, trajectory" \
  "$(echo "$t1 - $t0" | bc) s, tuner $(echo "$u1 - $u0" | bc) s"
for pid in "${pids[@]}"; do kill -INT "$pid" 2>/dev/null || true; done
wait || true
grep -h 'demand' "$work/evaluator.log" | head -3
rm -rf "$work"
