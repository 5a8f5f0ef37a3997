# shellcheck shell=bash
# Source me: `source scripts/env.sh`. Gives a shell with the ROS 2 Jazzy underlay (system
# /opt/ros/jazzy, else the repo-local venv of wheels), the workspace overlay, and discovery
# that never leaves this machine.
# ROS setup files read unset variables: relax `set -u` while sourcing them, restore it after.
case $- in *u*) _gn_nounset=1; set +u ;; *) _gn_nounset=0 ;; esac
GN_REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
export GN_REPO
GN_VENV="${GN_VENV:-$GN_REPO/.venv}"
export GN_VENV

if [ -f /opt/ros/jazzy/setup.bash ]; then
  # shellcheck disable=SC1091
  source /opt/ros/jazzy/setup.bash
  GN_ROS_SOURCE=system
else
  GN_ROS_SOURCE=wheels
fi
export GN_ROS_SOURCE

if [ -f "$GN_VENV/bin/activate" ]; then
  # shellcheck disable=SC1091
  source "$GN_VENV/bin/activate"
  if [ "$GN_ROS_SOURCE" = wheels ]; then
    # The venv is the underlay: it has no local_setup.*, so name it for ament and CMake.
    case ":${AMENT_PREFIX_PATH:-}:" in *":$GN_VENV:"*) ;; *) export AMENT_PREFIX_PATH="$GN_VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
    case ":${CMAKE_PREFIX_PATH:-}:" in *":$GN_VENV:"*) ;; *) export CMAKE_PREFIX_PATH="$GN_VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" ;; esac
  fi
fi

if [ -f "$GN_REPO/ros2_ws/install/setup.bash" ]; then
  # shellcheck disable=SC1091
  source "$GN_REPO/ros2_ws/install/setup.bash"
fi

# Discovery stays on loopback; keep a domain the user chose, else one derived from the repo path
# so that every shell of this checkout sees the same nodes.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
if [ -z "${ROS_DOMAIN_ID:-}" ]; then
  ROS_DOMAIN_ID=$(( $(printf '%s' "$GN_REPO" | cksum | cut -d' ' -f1) % 100 + 1 ))
  export ROS_DOMAIN_ID
fi
export PYTHONUNBUFFERED=1
if [ "$_gn_nounset" = 1 ]; then set -u; fi
unset _gn_nounset
