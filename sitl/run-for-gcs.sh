#!/usr/bin/env bash
# Start the SITL (real time) and the AFTTCS companion for a ground tool; Ctrl-C stops both.
#   sitl/run-for-gcs.sh [INSTANCE] [CONTROLLER] [SPEED] [PLANT]
# The vehicle starts landed and disarmed at home. Instance i (PX4's scheme, sitl/README.md):
# GCS stream to udp 127.0.0.1:14550 from 18570+i, system id 1+i; the companion on 14540+i
# (14680+i-10 from i = 10), the SITL's offboard port 14580+i. PLANT (nonlinear by default;
# rigid_body for a motor loss beyond the yaw-balanced envelope) goes to both.
set -euo pipefail
cd "$(dirname "$0")/.."
I=${1:-0}; CTRL=${2:-afttcs}; SPEED=${3:-1}; PLANT=${4:-nonlinear}
if [ ! -x .venv/bin/qafttc-mav ]; then
  python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]'
fi
.venv/bin/qafttc-mav sitl --instance "$I" --speed "$SPEED" --plant "$PLANT" &
SITL=$!
.venv/bin/qafttc-mav companion --instance "$I" --controller "$CTRL" --plant "$PLANT" &
COMP=$!
trap 'kill $SITL $COMP 2>/dev/null; wait 2>/dev/null' INT TERM EXIT
echo "SITL instance $I (system id $((1+I))): GCS stream to udp:14550 from 18570+$I; companion ($CTRL), plant $PLANT. Ctrl-C stops."
wait
