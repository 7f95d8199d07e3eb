#!/usr/bin/env bash
# Side-by-side wall time of PPO on HalfCheetah-v5 at equal steps: ara3c's `train --algo ppo`
# against scripts/torch_ppo.py (a port of CleanRL's ppo_continuous_action.py, same settings)
# with torch at 1 and 2 threads; then, for scale, the environment alone: ara3c's
# `bench --env-only` (its env rate and MuJoCo's physics-only rate) and Gymnasium's
# HalfCheetah-v5 under CleanRL's wrappers with random actions.
#
#   scripts/ppo_side_by_side.sh [STEPS]      (default 102400 = 50 updates of 2048)
#
# Environment: ARA3C (binary, default target/release/ara3c), PY (a python with torch,
# gymnasium 1.4 and mujoco, default /work/torchvenv/bin/python), SEED (default 0),
# ENV_STEPS (steps of the env-only measurements, default 200000; 0 skips them).
# Timings are wall clock on whatever else the machine is doing: `uptime` is printed before and after.
# On a busy 2-core machine torch's 2-thread run can be many times slower than its 1-thread run:
# libgomp's threads spin-wait for each tiny (64-row) op while other processes hold the cores.
# OMP_WAIT_POLICY=PASSIVE in the environment (inherited by torch_ppo.py) avoids that.
set -euo pipefail

STEPS=${1:-102400}
HERE=$(cd "$(dirname "$0")" && pwd)
ARA3C=${ARA3C:-$HERE/../target/release/ara3c}
PY=${PY:-/work/torchvenv/bin/python}
SEED=${SEED:-0}
ENV_STEPS=${ENV_STEPS:-200000}
ENV_ID=HalfCheetah-v5
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT

echo "# $(date -u +%FT%TZ)  $(nproc) cores  steps=$STEPS seed=$SEED"
echo "# uptime before: $(uptime)"

# --- ara3c ---------------------------------------------------------------------------------
"$ARA3C" train --algo ppo --env "$ENV_ID" --steps "$STEPS" --seed "$SEED" --quiet --out "$TMP/ara3c" >"$TMP/ara3c.log" 2>&1 \
  || { cat "$TMP/ara3c.log" >&2; exit 1; }
read -r A_STEPS A_SEC A_SPS A_RET < <("$PY" - "$TMP/ara3c" <<'EOF'
import csv, json, sys
s = json.load(open(sys.argv[1] + "/summary.json"))
rets = [float(r["protagonist_return"]) for r in csv.DictReader(open(sys.argv[1] + "/progress.csv"))][-10:]
print(s["global_steps"], s["wall_seconds"], s["steps_per_second"], sum(rets) / len(rets) if rets else None)
EOF
)
echo "# ara3c done: $A_STEPS steps in ${A_SEC}s"

# --- torch (CleanRL port) ------------------------------------------------------------------
declare -A T_STEPS T_SEC T_SPS T_RET
for th in 1 2; do
  "$PY" "$HERE/torch_ppo.py" --env-id "$ENV_ID" --total-timesteps "$STEPS" --seed "$SEED" --threads "$th" \
    >"$TMP/torch$th.log" 2>&1 || { cat "$TMP/torch$th.log" >&2; exit 1; }
  read -r s sec sps ret < <(tail -n 1 "$TMP/torch$th.log" | "$PY" -c '
import json, sys
j = json.loads(sys.stdin.read())
print(j["steps"], j["seconds"], j["steps_per_second"], j["last_10_episode_returns_mean"])')
  T_STEPS[$th]=$s; T_SEC[$th]=$sec; T_SPS[$th]=$sps; T_RET[$th]=$ret
  echo "# torch threads=$th done: $s steps in ${sec}s"
done

# --- environment alone ---------------------------------------------------------------------
BENCH_LINE="" ; PHYS_LINE="" ; GYM_SPS=""
if [ "$ENV_STEPS" -gt 0 ]; then
  "$ARA3C" bench --env "$ENV_ID" --env-only --steps "$ENV_STEPS" >"$TMP/bench.log" 2>&1 \
    || { cat "$TMP/bench.log" >&2; exit 1; }
  BENCH_LINE=$(grep -E '^env, 1 thread' "$TMP/bench.log" || true)
  PHYS_LINE=$(grep -E '^MuJoCo physics only' "$TMP/bench.log" || true)
  GYM_SPS=$(TORCH_PPO="$HERE/torch_ppo.py" "$PY" - "$ENV_ID" "$ENV_STEPS" <<'EOF'
import importlib.util, os, sys, time
spec = importlib.util.spec_from_file_location("torch_ppo", os.environ["TORCH_PPO"])
tp = importlib.util.module_from_spec(spec); spec.loader.exec_module(tp)
env_id, n = sys.argv[1], int(sys.argv[2])
env = tp.make_env(env_id, 0.99)()
env.reset(seed=0); env.action_space.seed(0)
t = time.time()
for _ in range(n):
    _, _, term, trunc, _ = env.step(env.action_space.sample())
    if term or trunc:
        env.reset()
print(n / (time.time() - t))
EOF
)
fi

echo "# uptime after:  $(uptime)"
echo
"$PY" - "$STEPS" "$A_STEPS" "$A_SEC" "$A_SPS" "$A_RET" \
  "${T_STEPS[1]}" "${T_SEC[1]}" "${T_SPS[1]}" "${T_RET[1]}" \
  "${T_STEPS[2]}" "${T_SEC[2]}" "${T_SPS[2]}" "${T_RET[2]}" \
  "$BENCH_LINE" "$PHYS_LINE" "$GYM_SPS" <<'EOF'
import sys
a = sys.argv[1:]
steps = int(a[0])
rows = [("ara3c (Rust)", a[1], a[2], a[3], a[4], "last 10"),
        ("torch_ppo.py, 1 thread", a[5], a[6], a[7], a[8], "last 10"),
        ("torch_ppo.py, 2 threads", a[9], a[10], a[11], a[12], "last 10")]
t1 = float(a[7])
print(f"PPO on HalfCheetah-v5, {steps} steps ({steps // 2048} updates of 2048)")
print(f"{'implementation':<26}{'steps':>9}{'seconds':>10}{'steps/s':>10}{'vs torch 1t':>13}{'vs torch 2t':>13}   return (episodes)")
t2 = float(a[11])
for name, s, sec, sps, ret, which in rows:
    sps = float(sps)
    r = "n/a" if ret in ("None", "") else f"{float(ret):.0f}"
    print(f"{name:<26}{int(s):>9}{float(sec):>10.1f}{sps:>10.0f}{sps / t1:>12.2f}x{sps / t2:>12.2f}x   {r} ({which})")
bench, phys, gym = a[13], a[14], a[15]
if bench or phys or gym:
    print()
    print("environment alone (random actions, no learning):")
    if bench:
        print("  ara3c bench:", bench)
    if phys:
        print("  ara3c bench:", phys)
    if gym:
        print(f"  Gymnasium HalfCheetah-v5 + CleanRL's wrappers, 1 thread: {float(gym) / 1000:.1f}k steps/s")
EOF
