#!/usr/bin/env bash
# Start the SITL (real time) and the AFTTCS companion for a ground tool; Ctrl-C stops both.
#   sitl/run-for-gcs.sh [INSTANCE] [CONTROLLER] [SPEED]
# Instance i: GCS link -> udp 127.0.0.1:14550+i (the SITL listens on 18570+i),
#             companion on 14540+i, SITL offboard port 14580+i. System id 1+i.
set -euo pipefail
cd "$(dirname "$0")/.."
I=${1:-0}; CTRL=${2:-afttcs}; SPEED=${3:-1}
if [ ! -x .venv/bin/qafttc-mav ]; then
  python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]'
fi
.venv/bin/qafttc-mav sitl --instance "$I" --speed "$SPEED" --scenario hover &
SITL=$!
.venv/bin/qafttc-mav companion --instance "$I" --controller "$CTRL" &
COMP=$!
trap 'kill $SITL $COMP 2>/dev/null; wait 2>/dev/null' INT TERM EXIT
echo "SITL instance $I (sysid $((1+I))): GCS on udp:14550+$I, companion ($CTRL) on 14540+$I. Ctrl-C stops."
wait
