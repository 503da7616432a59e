# Enter the FlexBot environment in this shell:   source scripts/env.sh
# (run ./scripts/setup once first; ./scripts/demo and ./scripts/test do it for you).
# Afterwards `ros2 run`, `ros2 topic list|echo|hz|info`, `ros2 service list|call`,
# `ros2 action list|info|send_goal`, `ros2 node list`, `ros2 param list|get|set`, `ros2 bag ...`,
# `ros2 interface show`
# work, with the real ros2cli where ROS is installed and the fallback tools/ros2 elsewhere.
_flexbot_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
if [[ ! -x "$_flexbot_root/.venv/bin/python" || ! -f "$_flexbot_root/ros2_ws/install/setup.bash" ]]; then
  echo "FlexBot is not set up yet: run $_flexbot_root/scripts/setup first" >&2
  return 1 2>/dev/null || exit 1
fi
if [[ -f /opt/ros/jazzy/setup.bash ]]; then
  # shellcheck disable=SC1091
  source /opt/ros/jazzy/setup.bash
  # shellcheck disable=SC1091
  source "$_flexbot_root/.venv/bin/activate"
else
  # shellcheck disable=SC1091
  source "$_flexbot_root/.venv/bin/activate"
  export AMENT_PREFIX_PATH="$_flexbot_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
  export CMAKE_PREFIX_PATH="$_flexbot_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
  # The wheels' bootstrap re-executes every Python process once to set LD_LIBRARY_PATH; set it
  # here so processes start once (ros2-on-pypi.md step 6).
  _flexbot_ld=$("$_flexbot_root/.venv/bin/python" -c 'import ros_wheels_bootstrapper as b; print(b.get_ros_paths())' 2>/dev/null)
  if [[ -n "$_flexbot_ld" ]]; then
    export LD_LIBRARY_PATH="$_flexbot_ld"
    export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
  fi
  unset _flexbot_ld
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# shellcheck disable=SC1091
source "$_flexbot_root/ros2_ws/install/setup.bash"
export FLEXBOT_ROOT="$_flexbot_root"
unset _flexbot_root
