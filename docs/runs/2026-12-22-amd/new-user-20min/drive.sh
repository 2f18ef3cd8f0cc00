#!/bin/bash
# A new user's first 20 minutes from a fresh clone, driven as typed at a terminal (issue 31).
# Every printed command is pasted as printed; the transcript is this script's stdout.
set -u
T0=$(date +%s)
CLONE=/tmp/nu
OUT=/work/runs/newuser
say() { echo; echo "[$(date -u +%T)] $*"; }
paste_cmd() { echo "\$ $*"; (cd $CLONE && eval "$*") 2>&1; echo "(exit $?)"; }
rm -rf $CLONE
say "git clone the project"
git clone -q /work/main $CLONE && git -C $CLONE log --oneline -1 | cut -c1-60
cd $CLONE
say "make run (in its own terminal: its output is make-run.log; Ctrl-C later)"
setsid bash -c "cd $CLONE && export PATH=$CLONE/.venv/bin:\$PATH && exec make run" > $OUT/make-run.log 2>&1 < /dev/null &
MAKE_PGID=$!
# the dashboard: wait for its line, then for the first evaluation on the page
for i in $(seq 1 600); do grep -q "^dashboard: http" $OUT/make-run.log 2>/dev/null && break; sleep 2; done
say "make run printed: $(grep -m1 '^dashboard: ' $OUT/make-run.log)"
sleep ${WATCH_S:-780}
say "the dashboard in a browser (headless Chromium over the DevTools protocol), as opened from that line"
(cd $CLONE && .venv/bin/python - <<'PY'
import sys, time
from pathlib import Path
sys.path.insert(0, "tests")
from support.cdp import Browser
from support.dashboard import find_chromium
with Browser(find_chromium(), width=1480, height=1300) as b:
    b.open("http://127.0.0.1:8080/")
    b.wait("document.readyState === 'complete'", 30, "the page")
    b.wait("Number(document.getElementById('eval-chart').dataset.points) > 0", 120, "an evaluation on the chart")
    time.sleep(4)
    chips = b.eval("[...document.querySelectorAll('#headline .chip')].map(c => c.textContent)")
    rows = b.eval("[...document.querySelectorAll('#eval-table tbody tr')].map(r => [...r.children].map(t => t.textContent).join(' | '))")
    health = b.eval("[...document.querySelectorAll('#health li')].map(l => l.textContent)")
    best = b.eval("document.getElementById('eval-chart').dataset.best")
    b.screenshot(Path("/work/runs/newuser/dashboard.png"))
print("headline:", *chips, sep="\n  ")
print("health:", *health, sep="\n  ")
print("best on the chart:", best)
print("the newest evaluations:", *rows, sep="\n  ")
print("screenshot: dashboard.png")
PY
) 2>&1 | grep -v "^\[.*:ERROR:\|DevTools listening"
sleep ${AFTER_S:-60}
say "Ctrl-C in the make run terminal (SIGINT to its foreground process group)"
kill -INT -- -$MAKE_PGID
for i in $(seq 1 120); do kill -0 $MAKE_PGID 2>/dev/null || break; sleep 1; done
say "make run ended; its last lines:"
tail -16 $OUT/make-run.log
say "paste each command the stop summary printed"
export PATH=$CLONE/.venv/bin:$PATH
for cmd in $(grep -E '^  (export the best weights|every evaluation|TensorBoard|resume): ' $OUT/make-run.log | sed -E 's/^  [^:]+: +//' | tr ' ' '\a'); do
  cmd=$(echo "$cmd" | tr '\a' ' ')
  case "$cmd" in
    "tat tensorboard"*)
      echo "\$ $cmd   (opened for 20 s, then Ctrl-C)"
      (cd $CLONE && setsid $cmd > $OUT/tensorboard.log 2>&1 & echo $! > $OUT/tb.pid)
      sleep 20
      port=$(grep -oE 'http://[0-9.]+:[0-9]+' $OUT/tensorboard.log | head -1)
      echo "$(tail -2 $OUT/tensorboard.log)"
      echo "GET ${port:-http://127.0.0.1:6006}/ -> $(curl -s -o /dev/null -w '%{http_code}' ${port:-http://127.0.0.1:6006}/)"
      echo "scalar tags: $(curl -s "${port:-http://127.0.0.1:6006}/data/plugin/scalars/tags" | head -c 400)"
      kill -INT -- -$(cat $OUT/tb.pid); sleep 2 ;;
    "tat run"*)
      echo "\$ $cmd   (a resume: 90 s, then Ctrl-C)"
      (cd $CLONE && setsid $cmd > $OUT/resume.log 2>&1 < /dev/null & echo $! > $OUT/resume.pid)
      sleep 90
      kill -INT -- -$(cat $OUT/resume.pid)
      for i in $(seq 1 120); do kill -0 $(cat $OUT/resume.pid) 2>/dev/null || break; sleep 1; done
      grep -E "resum|^run 'default'|seed" $OUT/resume.log | head -6 ;;
    "tat eval --report"*) paste_cmd "$cmd | tail -4" ;;
    *) paste_cmd "$cmd" ;;
  esac
done
say "a comparison's report, from docs/results.md (a kept store, read-only)"
paste_cmd "git status --short docs/runs | head -3; tat compare --report --dir docs/runs/2026-12-18-amd/compare-30m-7e081dd | head -12; git status --short docs/runs | head -3"
say "done: $(( ($(date +%s) - T0) / 60 )) minutes from the clone"
