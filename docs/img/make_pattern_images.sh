#!/usr/bin/env bash
# The final state of every named pattern, made by `oet run` (docs/patterns.md shows them).
# Usage: bash docs/img/make_pattern_images.sh   (from the repository root)
set -euo pipefail
out="${TMPDIR:-/tmp}/oet-pattern-runs"
for name in $(python -c "from oet_gym.patterns import PATTERNS; print(' '.join(sorted(PATTERNS)))"); do
  oet run --pattern "$name" --policy cbs --seed 0 --out "$out/$name" --quiet
  cp "$out/$name/final.png" "docs/img/patterns/$name.png"
done
