#!/usr/bin/env bash
# Commits the finished cells of running (or finished) sweeps together with the book pages
# generated from them, so that the book test (pages in step with the committed cells) holds
# at every commit and nothing computed is lost if the machine goes away.
#
#   scripts/commit-cells.sh "Maze Fig. 9 (L200): PT seed 4" book/data/maze-fig9-L200 [DIR…]
#
# Stages every cell folder of the DIRs that has a result.json (cells in flight have none and
# stay out), the DIRs' cells.json and table.md (rewritten from every finished cell),
# regenerates every page with a report block (`pbrl report --update`, built from this
# checkout), repeats while a cell finished meanwhile,
# and commits. Run it from anywhere inside the repository.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
[ $# -ge 2 ] || { echo "usage: $0 MESSAGE DIR..." >&2; exit 2; }
msg=$1
shift
for dir in "$@"; do
  [ -d "$dir/cells" ] || { echo "$dir: no cells/ folder (not a sweep directory)" >&2; exit 2; }
done
mapfile -t pages < <(grep -rl --include='*.md' '^<!-- pbrl report ' book/src)
updates=()
for p in "${pages[@]}"; do updates+=(--update "$p"); done
cargo build -q -p pbrl
for _ in 1 2 3 4; do
  for dir in "$@"; do
    for cell in "$dir"/cells/*/; do
      if [ -f "$cell/result.json" ]; then git add "$cell"; fi
    done
    # The directory's table from every finished cell (what a sweep of this checkout writes at
    # its end; a running sweep's older binary may have written another).
    target/debug/pbrl report --dir "$dir" > "$dir/table.md.tmp" && mv "$dir/table.md.tmp" "$dir/table.md"
    for f in cells.json table.md; do
      if [ -f "$dir/$f" ]; then git add "$dir/$f"; fi
    done
  done
  target/debug/pbrl report "${updates[@]}"
  left=""
  for dir in "$@"; do
    left+=$(git ls-files --others --exclude-standard -- "$dir/cells/*/result.json")
  done
  [ -z "$left" ] && break
done
git add "${pages[@]}" book/src/results/img
git commit -q -m "$msg"
git log --oneline -1
