#!/usr/bin/env bash
# Does training end on a good policy? (issue 14)
#
# For each algorithm and setting below, trains SEEDS runs with the defaults (10 000 episodes,
# 2 workers) plus the setting's flags, then evaluates the final policy and the best policy
# (--policy-choice best) with `ara3c eval` (deterministic, 100 episodes, seed 0: initial states
# the in-training evaluations never see), and counts how many score >= THRESHOLD.
# Then the cost: wall time and env-steps/s with --eval-every 500 against none, interleaved.
#
# Usage: scripts/best_policy_study.sh [SEEDS] [OUT]      (defaults 10, /tmp/best-study)
# Env: ARA3C (binary, default target/release/ara3c), ALGOS (default "a3c ar-a3c"),
#      COST_REPEATS (default 5; 0 skips the cost measurement).
set -euo pipefail
SEEDS=${1:-10}
OUT=${2:-/tmp/best-study}
B=${ARA3C:-target/release/ara3c}
ALGOS=${ALGOS:-"a3c ar-a3c"}
THRESHOLD=-200
REPEATS=${COST_REPEATS:-5}
mkdir -p "$OUT"

mean_of() { jq -r '.stats.mean' <<<"$1"; }

settings_for() {
  case $1 in
    a3c) printf '%s\n' "constant|--eval-every 500" "linear|--eval-every 500 --lr-schedule linear" ;;
    ar-a3c) printf '%s\n' "constant|--eval-every 500" "linear|--eval-every 500 --lr-schedule linear" \
      "constant+select_on=adversary|--eval-every 500 --select-on adversary" ;;
  esac
}

echo "algo,setting,seed,final,best,final_vs_own,best_vs_own,best_episode,best_score_in_training,train_seconds" > "$OUT/runs.csv"
for algo in $ALGOS; do
  while IFS='|' read -r name flags; do
    for seed in $(seq 0 $((SEEDS - 1))); do
      dir="$OUT/$algo-${name//[+=]/-}-seed$seed"
      rm -rf "$dir"
      # shellcheck disable=SC2086
      "$B" train --algo "$algo" --seed "$seed" --out "$dir" --quiet $flags
      final=$(mean_of "$("$B" eval --policy "$dir" --json)")
      best=$(mean_of "$("$B" eval --policy "$dir" --policy-choice best --json)")
      # AR-A3C: also against the run's own adversary at its D (what select_on=adversary selects on).
      fo="" bo=""
      if [ "$algo" != a3c ]; then
        fo=$(mean_of "$("$B" eval --policy "$dir" --adversary own --json)")
        bo=$(mean_of "$("$B" eval --policy "$dir" --policy-choice best --adversary own --json)")
      fi
      read -r be bs secs < <(jq -r '"\(.best_episode) \(.best_score) \(.wall_seconds)"' "$dir/summary.json")
      echo "$algo,$name,$seed,$final,$best,$fo,$bo,$be,$bs,$secs" >> "$OUT/runs.csv"
    done
  done < <(settings_for "$algo")
done

echo "per run: $OUT/runs.csv"
echo
echo "| algo | setting (all with --eval-every 500) | final >= $THRESHOLD | best >= $THRESHOLD | final mean | best mean | final vs own adversary | best vs own adversary |"
echo "|---|---|---|---|---|---|---|---|"
awk -F, -v t=$THRESHOLD 'NR > 1 {
    k = $1 "|" $2; n[k]++; if (!(k in order)) { order[k] = ++m; keys[m] = k }
    f[k] += ($4 >= t); b[k] += ($5 >= t); fs[k] += $4; bs[k] += $5; fo[k] += $6; bo[k] += $7 }
  END { for (i = 1; i <= m; i++) { k = keys[i]; split(k, p, "|");
    own = (p[1] == "a3c") ? "| - | - |" : sprintf("| %.1f | %.1f |", fo[k]/n[k], bo[k]/n[k])
    printf "| %s | %s | %d/%d | %d/%d | %.1f | %.1f %s\n", p[1], p[2], f[k], n[k], b[k], n[k], fs[k]/n[k], bs[k]/n[k], own } }' "$OUT/runs.csv"

if [ "$REPEATS" -gt 0 ]; then
  echo
  echo "cost, --algo a3c, defaults, $REPEATS runs each, interleaved:"
  echo "eval_every,run,wall_seconds,steps_per_second" > "$OUT/cost.csv"
  for r in $(seq 1 "$REPEATS"); do
    for every in 0 500; do
      dir="$OUT/cost-$every-$r"
      rm -rf "$dir"
      "$B" train --algo a3c --seed "$r" --out "$dir" --quiet --eval-every "$every"
      jq -r --arg e "$every" --arg r "$r" '"\($e),\($r),\(.wall_seconds),\(.steps_per_second)"' "$dir/summary.json" >> "$OUT/cost.csv"
      rm -rf "$dir"
    done
  done
  awk -F, 'NR > 1 { n[$1]++; w[$1] += $3; s[$1] += $4 }
    END { for (e in n) printf "  eval_every %-4s mean wall %.3f s, mean %.2fM steps/s\n", e, w[e]/n[e], s[e]/n[e]/1e6 }' "$OUT/cost.csv" | sort
fi
