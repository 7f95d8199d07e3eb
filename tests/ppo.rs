//! PPO (`--algo ppo`, `src/algo/ppo.rs`): it learns a MuJoCo task in seconds and the generic tools
//! (eval, attack, the card, export) run on its policy; one seed gives the same bytes twice; a
//! run resumes and knows when it is finished; every disturber trains with it on a 3-D task with
//! an asymmetric action box; bad settings are one-line errors before training starts.

mod common;
use common::*;
use std::path::Path;

fn policy_bytes(dir: &Path) -> Vec<u8> {
    std::fs::read(dir.join("policy.safetensors")).unwrap()
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

/// PPO with CleanRL's settings balances InvertedPendulum-v5 within 30 720 steps (an untrained
/// policy holds the pole for about 10 steps); eval plays it through its observation normaliser;
/// the attack (a PPO adversary against the frozen protagonist), the card and the export run on
/// it; and the run recorded PPO's settings.
#[test]
fn ppo_learns_the_inverted_pendulum_and_the_tools_run_on_its_policy() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("ip");
    let r = run.to_str().unwrap();
    let said = ara3c(&[
        "train",
        "--algo",
        "ppo",
        "--env",
        "InvertedPendulum-v5",
        "--steps",
        "30720",
        "--out",
        r,
    ]);
    assert!(said.status.success(), "{}", stderr(&said));
    let err = stderr(&said);
    assert!(
        err.contains("(30720 steps, 1 environment, no adversary"),
        "{err}"
    );
    let s = summary(&run);
    assert_eq!(s["global_steps"], 30720, "{s}");
    assert_eq!(s["interrupted"], false, "{s}");
    let config = std::fs::read_to_string(run.join("config.toml")).unwrap();
    for line in [
        "algo = \"ppo\"",
        "gamma = 0.99",
        "actor_hidden = [64, 64]",
        "activation = \"tanh\"",
        "max_grad_norm = 0.5",
        "ppo_rollout = 2048",
    ] {
        assert!(config.contains(line), "config.toml lacks {line}:\n{config}");
    }
    let eval = ok(&["eval", "--policy", r, "--episodes", "10", "--json"]);
    let v: serde_json::Value = serde_json::from_str(&eval).unwrap();
    let mean = v["stats"]["mean"].as_f64().unwrap();
    assert!(
        mean >= 500.0,
        "PPO did not learn InvertedPendulum-v5: {mean}\n{eval}"
    );

    let attack = dir.path().join("attack");
    let out = ok(&[
        "attack",
        "--policy",
        r,
        "--episodes",
        "10",
        "--eval-episodes",
        "5",
        "--out",
        attack.to_str().unwrap(),
    ]);
    assert!(out.contains("best-response attacker"), "{out}");
    let attacker_cfg = std::fs::read_to_string(attack.join("config.toml")).unwrap();
    assert!(attacker_cfg.contains("algo = \"ppo\""), "{attacker_cfg}");
    assert!(
        attacker_cfg.contains("freeze_protagonist = true"),
        "{attacker_cfg}"
    );

    let card = dir.path().join("card");
    ok(&[
        "robustness",
        "--policy",
        r,
        "--episodes",
        "2",
        "--attack-episodes",
        "5",
        "--quiet",
        "--out",
        card.to_str().unwrap(),
    ]);
    let md = std::fs::read_to_string(card.join("card.md")).unwrap();
    assert!(md.contains("| ppo |"), "{md}");

    let onnx = dir.path().join("ip.onnx");
    let out = ok(&["export", "--policy", r, "--onnx", onnx.to_str().unwrap()]);
    assert!(
        out.contains("[batch, 4]") && out.contains("[-3, 3]"),
        "{out}"
    );
}

/// One seed twice ⇒ the same policy file; a run of 4096 steps resumed to 8192 finishes, and a
/// resume of a finished run has nothing to do; progress.csv counts steps.
#[test]
fn ppo_is_reproducible_and_resumes_by_steps() {
    let dir = tempfile::tempdir().unwrap();
    let train = |out: &Path, steps: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--algo",
            "ppo",
            "--steps",
            steps,
            "--seed",
            "3",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        ara3c(&args)
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    // A switch on by default turns off with `=false`.
    let plain = dir.path().join("plain");
    let o = train(
        &plain,
        "2048",
        &["--normalize-obs=false", "--normalize-reward=false"],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let cfg = std::fs::read_to_string(plain.join("config.toml")).unwrap();
    assert!(cfg.contains("normalize_obs = false") && cfg.contains("normalize_reward = false"));
    let policy = ara3c::run::policy::load_policy(&plain).unwrap();
    assert!(policy.protagonist.params.obs_norm.is_none());
    for d in [&a, &b] {
        let o = train(d, "4096", &["--envs-per-worker", "2"]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    assert_eq!(
        policy_bytes(&a),
        policy_bytes(&b),
        "two runs of one seed differ"
    );
    // Another environment count is another run.
    let c = dir.path().join("c");
    assert!(train(&c, "4096", &[]).status.success());
    assert_ne!(policy_bytes(&a), policy_bytes(&c));

    let o = ara3c(&[
        "train",
        "--resume",
        a.to_str().unwrap(),
        "--steps",
        "8192",
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = summary(&a);
    assert_eq!(s["global_steps"], 8192, "{s}");
    assert_eq!(s["steps_planned"], 8192, "{s}");
    assert_ne!(policy_bytes(&a), policy_bytes(&b), "the resume trained");
    // The observation statistics came through the checkpoint: they are over every step.
    let resumed = ara3c::run::policy::load_policy(&a).unwrap();
    let count = resumed.protagonist.params.obs_norm.unwrap().stats.count;
    assert!(
        count >= 8192.0,
        "the normaliser restarted on resume: {count} observations"
    );
    let o = ara3c(&["train", "--resume", a.to_str().unwrap(), "--steps", "8192"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("already finished 8192 steps (ask for more with --steps N)"),
        "{}",
        stderr(&o)
    );
}

/// Every disturber with PPO on hover-3d (3-D thrust in an asymmetric box, a 3-D wind): a
/// learned adversary, a population, NR-MDP, domain randomisation and the adaptive curriculum
/// each train; the adversary's weights move (it learns) and the policy file holds it.
#[test]
fn every_disturber_trains_with_ppo_on_a_3d_task() {
    let dir = tempfile::tempdir().unwrap();
    let ranges = dir.path().join("randomize.toml");
    std::fs::write(&ranges, "[randomize]\ndrag = [0.05, 0.3]\n").unwrap();
    let ranges = ranges.to_str().unwrap();
    let cases: &[(&str, &[&str])] = &[
        ("none", &[]),
        ("learned", &["--adversary", "learned"]),
        (
            "population",
            &["--adversary", "learned", "--adversaries", "2"],
        ),
        (
            "nr",
            &[
                "--adversary",
                "learned",
                "--action-robust",
                "nr",
                "--alpha",
                "0.1",
            ],
        ),
        ("randomize", &["--config", ranges]),
        (
            "adaptive",
            &[
                "--adversary",
                "learned",
                "--curriculum",
                "adaptive",
                "--adaptive-band=-300,-100",
            ],
        ),
    ];
    for (name, flags) in cases {
        let out = dir.path().join(name);
        let mut args = vec![
            "train",
            "--algo",
            "ppo",
            "--env",
            "hover-3d",
            "--steps",
            "4096",
            "--ppo-rollout",
            "1024",
            "--envs-per-worker",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(*flags);
        let o = ara3c(&args);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        let policy = ara3c::run::policy::load_policy(&out).unwrap();
        assert_eq!(policy.protagonist.nets.actor.action_dim, 3, "{name}");
        assert!(policy.protagonist.params.obs_norm.is_some(), "{name}");
        let learned = *name != "none" && *name != "randomize";
        assert_eq!(policy.adversary.is_some(), learned, "{name}");
        if let Some(adv) = &policy.adversary {
            // Its log σ starts at 0: PPO's updates moved it.
            let log_std = adv.nets.actor.log_std(&adv.params.actor);
            assert!(
                log_std.iter().any(|&l| l != 0.0),
                "{name}: the adversary did not learn"
            );
        }
        let eval = ok(&["eval", "--policy", out.to_str().unwrap(), "--episodes", "3"]);
        assert!(eval.contains("return: mean"), "{name}: {eval}");
    }
}

/// Settings PPO cannot run with are refused in one line naming the field, before any run
/// directory exists.
#[test]
fn bad_ppo_settings_are_refused_in_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("never");
    let o = out.to_str().unwrap();
    let cases: &[(&[&str], &str)] = &[
        (&["--ppo-minibatches", "5000"], "ppo_minibatches"),
        (&["--ppo-epochs", "0"], "ppo_epochs"),
        (&["--ppo-clip", "-0.2"], "ppo_clip"),
        (&["--gae-lambda", "1.5"], "gae_lambda"),
        (
            &["--ppo-rollout", "1001", "--envs-per-worker", "2"],
            "ppo_rollout",
        ),
        (&["--hogwild"], "hogwild"),
        (&["--adam-eps", "0"], "adam_eps"),
        (
            &["--curriculum", "linear", "--adversary", "learned"],
            "curriculum",
        ),
    ];
    for (flags, field) in cases {
        let mut args = vec!["train", "--algo", "ppo", "--out", o];
        args.extend(*flags);
        assert_clear_error(&ara3c(&args), field);
        assert!(!out.exists(), "{flags:?} left a run directory");
    }
    // A steps budget for A3C needs a schedule that does not run over the episodes.
    assert_clear_error(
        &ara3c(&["train", "--algo", "a3c", "--steps", "1000", "--out", o]),
        "lr_schedule",
    );
}
