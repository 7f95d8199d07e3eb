//! Stage 6: a freshly trained best-response attacker against every run.

use super::claims::difference;
use super::*;

/// Stage 6: trains a best-response adversary against each run and compares the drops.
pub(super) fn best_response(c: &mut Ctx<'_>) -> Result<()> {
    let (s, stop) = (c.s, c.stop);
    let report = &mut c.report;
    let claims = &mut c.claims;
    let mut attacks: Vec<(Algo, AttackReport)> = vec![];
    for algo in ALGOS {
        for seed in 0..s.seeds {
            say(
                s,
                &format!("[6/{STAGES}] best-response attack on {algo} seed {seed}"),
            );
            let dir = run_dir(s, algo, seed);
            let out = dir.join(format!("attack-d{DIFFICULTY}"));
            let report_path = s.out.join(format!("attack-{algo}-seed{seed}.json"));
            let key = serde_json::json!({
                "attack_episodes": s.attack_episodes,
                "difficulty": DIFFICULTY,
                "seed": seed,
                "eval_episodes": s.eval_episodes,
                "eval_seed": EVAL_SEED,
                "policy": fingerprint(&dir)?,
            });
            let r: AttackReport = cached(s, &report_path, key, || {
                if out.exists() {
                    std::fs::remove_dir_all(&out)?;
                }
                attack::attack(
                    &AttackSettings {
                        run: dir.clone(),
                        policy_choice: None,
                        difficulty: DIFFICULTY,
                        episodes: s.attack_episodes,
                        seed: seed as u64,
                        eval_episodes: s.eval_episodes,
                        eval_seed: EVAL_SEED,
                        out: out.clone(),
                        quiet: true,
                        workers: None,
                    },
                    stop,
                )
            })?;
            attacks.push((algo, r));
        }
    }
    let loss = |algo: Algo| -> Vec<f64> {
        attacks
            .iter()
            .filter(|a| a.0 == algo)
            .map(|a| a.1.best_response.mean)
            .collect()
    };
    let clean_of = |algo: Algo| -> Vec<f64> {
        attacks
            .iter()
            .filter(|a| a.0 == algo)
            .map(|a| a.1.clean.mean)
            .collect()
    };
    let _ = writeln!(
        report,
        "## Best-response attack (D = {DIFFICULTY}, {} attacker episodes per run)\n\n\
         \"clean\" is the protagonist with no adversary on the same {} evaluation episodes and seeds as the \
         Clean section; \"under best response\" replays those episodes against the attacker trained on that run.\n\n\
         | algorithm | clean | under best response | drop |\n|---|---|---|---|",
        s.attack_episodes, s.eval_episodes
    );
    for algo in ALGOS {
        let (c, b) = (Stats::of(&clean_of(algo)), Stats::of(&loss(algo)));
        if let (Some(c), Some(b)) = (c, b) {
            let _ = writeln!(
                report,
                "| {algo} | {} | {} | {:.1} |",
                mean_with_ci(&c, 1),
                mean_with_ci(&b, 1),
                c.mean - b.mean
            );
        }
    }
    report.push('\n');
    let d = difference(&loss(Algo::ArA3c), &loss(Algo::A3c));
    claims.push(Claim::new(
        format!("AR-A3C keeps a higher return than A3C against a freshly trained best-response attacker (D = {DIFFICULTY})"),
        d,
        true,
    ));
    Ok(())
}
