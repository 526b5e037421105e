#!/usr/bin/env bash
# Screenshots of the TensorBoard dashboards of a real short run, taken in headless Chromium.
#   experiments/dashboard_screenshots.sh [RUN_DIR] [OUT_DIR]
# RUN_DIR: a main-job output directory (default: runs `experiments/run.py loop.n_train=8 loop.n_test=4`
# into /tmp/gtn_screens/run first); OUT_DIR: where the PNGs go (default docs/images).
# Needs tensorboard (the venv) and chromium (apt-get install -y chromium). TensorBoard listens on
# 127.0.0.1 only and is stopped at the end.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/.." && pwd)"
PY="${PYTHON:-python}"
RUN="${1:-/tmp/gtn_screens/run}"
OUT="${2:-$ROOT/docs/images}"
PORT="${PORT:-6006}"
if [ ! -d "$RUN/tensorboard" ]; then
  (cd "$ROOT" && PYTHONPATH="$ROOT" "$PY" experiments/run.py loop.n_train=8 loop.n_test=4 loop.progress=false \
    hydra.run.dir="$RUN")
fi
"$PY" -m tensorboard.main --logdir "$RUN/tensorboard" --host 127.0.0.1 --port "$PORT" >/tmp/gtn_tb.log 2>&1 &
TB=$!
trap 'kill $TB' EXIT
for _ in $(seq 60); do curl -sf "http://127.0.0.1:$PORT/" >/dev/null && break; sleep 1; done
shot() {  # name, url fragment
  local profile; profile="$(mktemp -d)"
  chromium --headless --no-sandbox --disable-gpu --disable-quic --no-first-run --disable-background-networking \
    --disable-component-update --disable-sync --user-data-dir="$profile" --hide-scrollbars \
    --window-size=1400,1000 --virtual-time-budget=20000 --screenshot="$OUT/$1.png" \
    "http://127.0.0.1:$PORT/$2" 2>/dev/null
  rm -rf "$profile"
}
shot tensorboard_timeseries "?darkMode=false#timeseries"
shot tensorboard_confidence "?darkMode=false#scalars&_smoothingWeight=0&_ignoreYOutliers=false&tagFilter=%5Econfidence"
shot tensorboard_queries "?darkMode=false#scalars&_smoothingWeight=0&_ignoreYOutliers=false&tagFilter=%5Equeries"
shot tensorboard_custom_scalars "?darkMode=false#custom_scalars&_smoothingWeight=0&_ignoreYOutliers=false"
shot tensorboard_hparams "?darkMode=false#hparams"
shot tensorboard_network "?darkMode=false#images"
echo "screenshots in $OUT"
