#!/bin/bash
# peak RSS of a fast PP 6v2 SARNet run (3 seeds, 160k budget, 2 segments, checkpoint every segment):
# before (/tmp/wtB: a clean worktree at cd80b96, no donation on the CPU) and after (/work/main: cd80b96 plus the donation, 376c781)
set -e
for v in before:/tmp/wtB after:/work/main; do
  name=${v%%:*}; dir=${v#*:}
  rm -rf /tmp/exp/donate_$name
  cd $dir
  /usr/bin/time -v env JAX_PLATFORMS=cpu PYTHONPATH=$dir python -m sarnet_jax train --preset fast/pp6v2/sarnet --seeds 3 --segments 2 --checkpoint-every 1 --no-eval --no-render --no-progress --run-dir /tmp/exp/donate_$name > /tmp/exp/donate_$name.log 2>&1
  grep "Maximum resident" /tmp/exp/donate_$name.log
  python - <<PY
import csv; rows=list(csv.DictReader(open('/tmp/exp/donate_$name/metrics.csv')))
print('$name', [(r['segment'], r['peak_rss_gib'], r['wall_s']) for r in rows])
PY
done
python - <<PY
import csv
a=list(csv.DictReader(open('/tmp/exp/donate_before/metrics.csv'))); b=list(csv.DictReader(open('/tmp/exp/donate_after/metrics.csv')))
diff=[(k, x[k], y[k]) for x,y in zip(a,b) for k in x if k not in ('wall_s','peak_rss_gib') and x[k]!=y[k]]
print('metrics identical:', not diff, diff[:3])
PY
