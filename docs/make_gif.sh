#!/usr/bin/env bash
# Regenerate docs/assets/bounce.gif and docs/assets/episode.png (see docs/render.md):
# record the default demonstrations, fit hit ⪰ move ⪰ orient with the defaults, then film
# and plot the same episode of that law at level rough.  About 40 s on 2 cores.
#   bash docs/make_gif.sh            # uses .venv/bin/prioctl
#   PRIOCTL=prioctl bash docs/make_gif.sh
set -euo pipefail
cd "$(dirname "$0")/.."
prioctl=${PRIOCTL:-.venv/bin/prioctl}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

"$prioctl" record --seed 0 -o "$work/demos.h5" --quiet
"$prioctl" fit "$work/demos.h5" --order hit,move,orient -o "$work/law.h5" >/dev/null
"$prioctl" render "$work/law.h5" --level rough --seed 0 --episode 0 \
  --seconds 6 --size 480x360 --fps 25 -o docs/assets/bounce.gif --quiet
"$prioctl" eval "$work/law.h5" --level rough --seed 0 --episodes 1 --cap 12 \
  --plot docs/assets/episode.png --quiet
