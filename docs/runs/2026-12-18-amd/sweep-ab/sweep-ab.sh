#!/bin/bash
# sweep-ab.sh ROUNDS: the search sweep rows before the layout refactor (d8a9fbc, /work/bench-d8a9, Python 3.11),
# now (/work/exp at HEAD, Python 3.11) and now on Python 3.13 (/work/main's venv), alternating.
out=/work/runs/sweep-ab; mkdir -p $out
for i in $(seq ${2:-1} ${1:-3}); do
  for side in old new new313; do
    case $side in old) tree=/work/bench-d8a9;; new) tree=/work/exp;; new313) tree=/work/main;; esac
    echo "$(date -u +%T) $side $i $(git -C $tree rev-parse --short HEAD) $($tree/.venv/bin/python -V)" >> $out/log
    (cd $tree && .venv/bin/python /work/runs/scripts/sweep.py 0) > $out/$side-$i.jsonl 2> $out/$side-$i.err
    echo "$(date -u +%T) $side $i rc $?" >> $out/log
  done
done
