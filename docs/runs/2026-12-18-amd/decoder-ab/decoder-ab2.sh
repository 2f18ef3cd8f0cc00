#!/bin/bash
# decoder-ab2.sh ROUNDS OLD NEW OUT: the search sweep rows and the TatClient/TatLink server-path rows at commit OLD
# and NEW, alternating, in one tree (/work/bench-d8a9, Python 3.11), under the same load.
out=$4; mkdir -p $out; tree=/work/bench-d8a9; here=$(cd "$(dirname "$0")" && pwd)  # sweep.py: ../sweep-ab (one copy)
for i in $(seq ${5:-1} $1); do
  for side in old new; do
    commit=$2; [ $side = new ] && commit=$3
    git -C $tree checkout -q --detach $commit
    echo "$(date -u +%T) $side $i $(git -C $tree rev-parse --short HEAD) $($tree/.venv/bin/python -V)" >> $out/log
    (cd $tree && .venv/bin/python $here/../sweep-ab/sweep.py 0 && .venv/bin/python $here/client-row.py) > $out/$side-$i.jsonl 2> $out/$side-$i.err
    echo "$(date -u +%T) $side $i rc $?" >> $out/log
  done
done
