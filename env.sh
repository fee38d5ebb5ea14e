# Source this file (bash): `source env.sh` activates the workspace's venv and ROS 2 overlay.
# It does not set up anything: `make setup` (or `make demo` / `make test`) does that first.
_xy_root=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
if [ ! -f "$_xy_root/install/setup.bash" ]; then
  echo "env.sh: the workspace is not built yet; run 'make setup' in $_xy_root first" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$_xy_root/.venv/bin/activate"
# The venv root is the ROS underlay prefix; colcon's setup script does not chain to it by itself.
export AMENT_PREFIX_PATH="$_xy_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_xy_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# colcon's setup scripts are not safe under `set -u`.
_xy_nounset=$(set +o | grep nounset)
set +u
# shellcheck disable=SC1091
source "$_xy_root/install/setup.bash"
eval "$_xy_nounset"
export ROS_LOG_DIR="${ROS_LOG_DIR:-$_xy_root/log/ros}"
# numba's compiled-kernel cache outside the sources (it would change the set-up's hash).
export NUMBA_CACHE_DIR="${NUMBA_CACHE_DIR:-$_xy_root/.cache/numba}"
# DDS must never leave this machine.
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
# The node executables (what `ros2 run <pkg> <exe>` would start), e.g. `xy_tune --help`.
for _xy_pkg in servo_axis_sim contour_eval ipso_tuner xy_tune; do
  case ":$PATH:" in
    *":$_xy_root/install/$_xy_pkg/lib/$_xy_pkg:"*) ;;
    *) PATH="$_xy_root/install/$_xy_pkg/lib/$_xy_pkg:$PATH" ;;
  esac
done
export PATH
unset _xy_root _xy_pkg _xy_nounset
