#!/usr/bin/env bash
# Run the paper's protocol (reproduce at seeds 0-9, study over 50 seeds, and
# every built-in rule at seeds 0-1) into OUT, or compare two such folders.
#   scripts/byte_identical.sh run OUT      # writes OUT/seedN, OUT/study, OUT/all-seedN
#   scripts/byte_identical.sh compare A B  # cmp results.json, tables.*, decisions.jsonl, study.json
set -euo pipefail
PY=${PYTHON:-python}
ALL=baseline,always,rule_1a,rule_1b,rule_2,conformal,conformal_joint,conformal_online,which_module,which_module_both,which_module_m1_first
case "$1" in
run)
  out=$2
  for s in 0 1 2 3 4 5 6 7 8 9; do
    $PY -m biteask.cli reproduce --seed "$s" --no-plots --out "$out/seed$s" >"$out.seed$s.log" 2>&1
  done
  for s in 0 1; do
    $PY -m biteask.cli reproduce --seed "$s" --no-plots --rules "$ALL" --out "$out/all-seed$s" >"$out.all$s.log" 2>&1
  done
  $PY -m biteask.cli reproduce --seed 3 --no-plots --rules "$ALL" --samples per-rule --out "$out/per-rule" >"$out.per-rule.log" 2>&1
  $PY -m biteask.cli reproduce --seed 4 --no-plots --rules "$ALL" --memory --out "$out/memory" >"$out.memory.log" 2>&1
  $PY -m biteask.cli study --seeds 10 --no-plots --rules "$ALL" --out "$out/study-all" >"$out.study-all.log" 2>&1
  $PY -m biteask.cli study --seeds 50 --no-plots --out "$out/study" >"$out.study.log" 2>&1
  ;;
compare)
  a=$2; b=$3; bad=0; n=0
  while IFS= read -r f; do
    rel=${f#"$a"/}
    n=$((n + 1))
    if ! cmp -s "$f" "$b/$rel"; then echo "DIFFERS: $rel"; bad=1; fi
  done < <(find "$a" -type f \( -name results.json -o -name 'tables.*' -o -name decisions.jsonl -o -name study.json \) | sort)
  echo "$n files compared"
  [ "$bad" = 0 ] && echo "byte-identical"
  exit "$bad"
  ;;
esac
