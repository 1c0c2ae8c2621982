#!/bin/bash
# Commit the compact records of finished runs under a runs folder (default:
# results/reproduction/runs), and nothing of the runs still in progress: a record is a folder
# with eval.json, curve.csv and actor.pt and no checkpoint or snapshots. Long studies run this
# every so often (DEVELOPERS.md, "Long runs"), so that the next session resumes from the
# repository.    usage: experiments/commit_records.sh [RUNS_DIR] [MESSAGE]
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-results/reproduction/runs}
added=0
for dir in "$runs"/*/; do
  dir=${dir%/}
  [ -f "$dir/eval.json" ] && [ -f "$dir/curve.csv" ] && [ -f "$dir/actor.pt" ] || continue
  [ ! -e "$dir/checkpoint.pt" ] && [ ! -d "$dir/policies" ] || continue
  if [ -n "$(git status --porcelain -- "$dir")" ]; then git add -- "$dir"; added=$((added + 1)); fi
done
if [ "$added" -gt 0 ]; then
  total=$(git ls-files "$runs" | grep -c '/eval.json$' || true)
  git commit -q -m "${2:-Compact records of finished runs}: $added more in $runs ($total in all)" -- "$runs"
  echo "committed $added record(s) of $runs ($total in all)"
else
  echo "no new finished records in $runs"
fi
