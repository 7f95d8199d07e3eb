//! The config's own tests: defaults, TOML, validation messages, resume compatibility.

use super::*;

#[test]
fn defaults_are_valid_and_round_trip_through_toml() {
    let cfg = TrainConfig::default();
    cfg.validate().unwrap();
    let back = TrainConfig::from_toml_str(&cfg.to_toml()).unwrap();
    assert_eq!(back, cfg);
}

#[test]
fn a_rig_is_driven_by_one_worker() {
    let rig = |workers, envs_per_worker| TrainConfig {
        env: "rig://ws://127.0.0.1:9090".into(),
        algo: Algo::A3c,
        workers,
        envs_per_worker,
        ..TrainConfig::default()
    };
    rig(1, 1).validate().unwrap();
    for (w, k, field) in [(2, 1, "`workers`"), (1, 2, "`envs_per_worker`")] {
        let err = rig(w, k).validate().unwrap_err().to_string();
        assert!(err.contains(field) && err.contains("--workers 1"), "{err}");
    }
}

#[test]
fn a_value_of_the_wrong_type_names_its_key_and_line_in_plain_words() {
    let err = TrainConfig::from_toml_str("seed = 3\nepisodes = 1e30\n")
        .unwrap_err()
        .to_string();
    assert!(err.starts_with("line 2: `episodes`: "), "{err}");
    assert!(
        err.contains("whole number") && !err.contains("usize"),
        "{err}"
    );
    let err = TrainConfig::from_toml_str("gamma = \"high\"")
        .unwrap_err()
        .to_string();
    assert!(err.contains("`gamma`") && err.contains("a number"), "{err}");
    let over = toml::Table::from_iter([("episodes".into(), toml::Value::Float(1e30))]);
    let err = TrainConfig::default()
        .with_overrides(over)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`episodes`") && err.contains("whole number"),
        "{err}"
    );
}

#[test]
fn every_field_but_the_tables_has_a_flag_with_its_default() {
    let fields = TrainConfig::fields();
    let defaults = toml::Table::try_from(TrainConfig::default()).unwrap();
    let names: Vec<&str> = fields.iter().map(|f| f.name).collect();
    let keys: Vec<&str> = defaults
        .iter()
        .filter(|(_, v)| !v.is_table())
        .map(|(k, _)| k.as_str())
        .collect();
    let (mut a, mut b) = (names.clone(), keys);
    a.sort();
    b.sort();
    assert_eq!(a, b);
    let f = |n: &str| fields::find(&fields, n, "config").unwrap().clone();
    assert_eq!(f("actor_hidden").default, "200");
    assert_eq!(f("rmsprop_eps").default, "1e-10");
    assert_eq!(f("algo").default, "ar-a3c");
    assert_eq!(f("freeze_protagonist").kind, Kind::Bool);
    assert!(fields
        .iter()
        .all(|f| !f.help.is_empty() && !f.help.contains('\n')));
    // Each flag's text, turned into a value, gives back the default.
    let mut flags = toml::Table::new();
    for f in &fields {
        flags.insert(f.name.to_string(), f.to_value(&f.default).unwrap());
    }
    assert_eq!(
        TrainConfig::default().with_overrides(flags).unwrap(),
        TrainConfig::default()
    );
}

#[test]
fn overrides_replace_keys_and_serde_names_bad_ones() {
    let base = TrainConfig {
        gamma: 0.8,
        ..Default::default()
    };
    let over: toml::Table = toml::from_str("episodes = 7\nactor_hidden = [64, 64]").unwrap();
    let cfg = base.with_overrides(over).unwrap();
    assert_eq!((cfg.episodes, cfg.gamma), (7, 0.8));
    assert_eq!(cfg.actor_hidden, vec![64, 64]);
    for (toml, key) in [
        ("algo = \"x\"", "ar-a3c"),
        ("episodes = 1.5", "episodes"),
        ("bogus = 1", "bogus"),
    ] {
        let over: toml::Table = toml::from_str(toml).unwrap();
        let err = base.with_overrides(over).unwrap_err().to_string();
        assert!(err.contains(key) && !err.contains('\n'), "{toml}: {err}");
    }
}

#[test]
fn a_file_over_a_base_changes_only_what_it_sets() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("over.toml");
    std::fs::write(&path, "difficulty = 0.4\n[physics]\nend_mass = 0.02\n").unwrap();
    let base = TrainConfig {
        env: "pendulum-v0".into(),
        gamma: 0.8,
        ..Default::default()
    };
    let cfg = TrainConfig::from_toml_file_over(&base, &path).unwrap();
    assert_eq!(
        (cfg.env.as_str(), cfg.gamma, cfg.difficulty),
        ("pendulum-v0", 0.8, 0.4)
    );
    assert_eq!(
        (cfg.physics.get("end_mass"), cfg.physics.get("m")),
        (Some(&toml::Value::Float(0.02)), None)
    );
    std::fs::write(&path, "\nbogus = 1\n").unwrap();
    let err = format!(
        "{:#}",
        TrainConfig::from_toml_file_over(&base, &path).unwrap_err()
    );
    assert!(err.contains("line 2") && err.contains("bogus"), "{err}");
}

#[test]
fn unknown_keys_and_bad_values_name_the_field() {
    let err = TrainConfig::from_toml_str("episodez = 3")
        .unwrap_err()
        .to_string();
    assert!(err.contains("episodez"), "{err}");
    let err = TrainConfig::from_toml_str("[perturb]\nnoise = 3")
        .unwrap_err()
        .to_string();
    assert!(err.contains("noise"), "{err}");
    for (toml, field) in [
        ("workers = 0", "workers"),
        ("envs_per_worker = 0", "envs_per_worker"),
        ("envs_per_worker = 4\nadversaries = 3", "envs_per_worker"),
        ("actor_lr = -1e-4", "actor_lr"),
        ("gamma = 1.5", "gamma"),
        ("critic_lr = nan", "critic_lr"),
        ("difficulty = -0.1", "difficulty"),
        ("env = \"cartpole\"", "env"),
        ("eval_every = 10\neval_episodes = 0", "eval_episodes"),
        ("algo = \"a3c\"\nselect_on = \"adversary\"", "select_on"),
        ("actor_hidden = [200, 0]", "actor_hidden"),
        ("[physics]\nm = 0", "physics"),
        ("[physics]\nmass = 3", "mass"),
        ("[physics]\nobs_noise = 0.1", "[perturb]"),
        ("env = \"bandit\"\n[physics]\ng = 9.8", "bandit"),
        ("[perturb]\nobs_noise = -1", "perturb"),
    ] {
        let cfg = TrainConfig::from_toml_str(toml).unwrap();
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains(field), "{toml}: {err}");
    }
}
