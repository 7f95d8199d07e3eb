//! The algorithm boundary: the run loop's observers, the checkpoint's generic layout, and the
//! flags derived from the config's field table.

use ara3c::algo::{self, EpisodeRecord, TrainState};
use ara3c::config::TrainConfig;
use ara3c::run::observer::RunObserver;
use ara3c::run::{self, RunOptions, Summary};
use safetensors::SafeTensors;
use std::cell::RefCell;
use std::rc::Rc;
use std::sync::atomic::AtomicBool;

#[derive(Default)]
struct Seen {
    started_at: Option<usize>,
    episodes: Vec<usize>,
    checkpoints: Vec<usize>,
    finished: Option<Summary>,
}

struct Recorder(Rc<RefCell<Seen>>);

impl RunObserver for Recorder {
    fn on_start(&mut self, _cfg: &TrainConfig, state: &TrainState) -> anyhow::Result<()> {
        self.0.borrow_mut().started_at = Some(state.next_episode);
        Ok(())
    }
    fn on_episode(&mut self, r: &EpisodeRecord) -> anyhow::Result<()> {
        self.0.borrow_mut().episodes.push(r.episode);
        Ok(())
    }
    fn on_checkpoint(&mut self, state: &TrainState) -> anyhow::Result<()> {
        self.0.borrow_mut().checkpoints.push(state.next_episode);
        Ok(())
    }
    fn on_finish(&mut self, summary: &Summary) -> anyhow::Result<()> {
        self.0.borrow_mut().finished = Some(summary.clone());
        Ok(())
    }
}

fn small() -> TrainConfig {
    TrainConfig {
        episodes: 25,
        workers: 1,
        checkpoint_every: 10,
        ..Default::default()
    }
}

#[test]
fn an_added_observer_sees_the_whole_run() {
    let tmp = tempfile::tempdir().unwrap();
    let seen = Rc::new(RefCell::new(Seen::default()));
    let opts = RunOptions {
        out: tmp.path().join("r"),
        quiet: true,
        ..Default::default()
    };
    let summary = run::train_run_with(
        small(),
        &opts,
        &AtomicBool::new(false),
        None,
        vec![Box::new(Recorder(seen.clone()))],
    )
    .unwrap();
    let seen = seen.borrow();
    assert_eq!(seen.started_at, Some(0));
    assert_eq!(seen.episodes, (0..25).collect::<Vec<_>>());
    // Two periodic checkpoints, then the final one.
    assert_eq!(seen.checkpoints, vec![10, 20, 25]);
    assert_eq!(seen.finished.as_ref(), Some(&summary));
}

#[test]
fn an_observer_error_stops_the_run_and_is_its_error() {
    struct Fails;
    impl RunObserver for Fails {
        fn on_episode(&mut self, r: &EpisodeRecord) -> anyhow::Result<()> {
            anyhow::ensure!(r.episode < 3, "observer gave up at episode {}", r.episode);
            Ok(())
        }
    }
    let tmp = tempfile::tempdir().unwrap();
    let opts = RunOptions {
        out: tmp.path().join("r"),
        quiet: true,
        ..Default::default()
    };
    let err = run::train_run_with(
        small(),
        &opts,
        &AtomicBool::new(false),
        None,
        vec![Box::new(Fails)],
    )
    .unwrap_err();
    assert!(err.to_string().contains("gave up at episode 3"), "{err}");
}

#[test]
fn checkpoints_store_every_agent_and_optimiser_state_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("r");
    let opts = RunOptions {
        out: dir.clone(),
        quiet: true,
        ..Default::default()
    };
    run::train_run(small(), &opts, &AtomicBool::new(false)).unwrap();
    let bytes = std::fs::read(dir.join("checkpoint.safetensors")).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut names: Vec<&str> = st.names().into_iter().collect();
    names.sort();
    let mut want = vec![];
    for agent in ["adversary", "protagonist"] {
        for net in ["actor", "critic"] {
            want.push(format!("{agent}.{net}.opt.ms"));
            want.push(format!("{agent}.{net}.params"));
        }
    }
    assert_eq!(names, want);
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    assert_eq!(meta["format_version"], "2");
    assert_eq!(meta["agents"], "protagonist,adversary");

    // A version-1 checkpoint (the old fixed layout) is refused with a message saying why.
    let key = b"\"format_version\":\"2\"";
    let at = bytes.windows(key.len()).position(|w| w == key).unwrap() + key.len() - 2;
    let mut old = bytes.clone();
    old[at] = b'1';
    std::fs::write(dir.join("checkpoint.safetensors"), &old).unwrap();
    let resume = RunOptions {
        resume: true,
        ..opts
    };
    let err = format!(
        "{:#}",
        run::train_run(
            TrainConfig {
                episodes: 30,
                ..small()
            },
            &resume,
            &AtomicBool::new(false)
        )
        .unwrap_err()
    );
    assert!(
        err.contains("version 1") && err.contains("reads version 2"),
        "{err}"
    );
}

#[test]
fn the_dispatch_builds_each_algorithms_agents() {
    let spec = ara3c::world::spec("pendulum-v1", &Default::default()).unwrap();
    let names = |algo: &str| {
        let cfg = TrainConfig::from_toml_str(&format!("algo = \"{algo}\"")).unwrap();
        algo::initial_state(&cfg, &spec).agent_names()
    };
    assert_eq!(names("ar-a3c"), "protagonist,adversary");
    assert_eq!(names("a3c"), "protagonist");
}

#[test]
fn every_config_field_has_a_flag_with_help_and_default() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["train", "--help"])
        .output()
        .unwrap();
    assert!(o.status.success());
    let help = String::from_utf8_lossy(&o.stdout);
    for f in TrainConfig::fields() {
        let flag = format!("--{}", f.flag());
        let line = help
            .lines()
            .find(|l| l.trim_start().starts_with(&flag))
            .unwrap_or_else(|| panic!("{flag} is not in train --help:\n{help}"));
        if f.kind == ara3c::fields::Kind::Bool {
            // A switch: `--flag` turns it on, `--flag=false` off.
            let shown = if f.default == "true" {
                "[default: on;"
            } else {
                "[default: off]"
            };
            assert!(line.contains(shown), "{line}");
        } else if f.default.is_empty() {
            // A field that is off unless given (`--tensorboard DIR`).
            assert!(line.contains("[default: none]"), "{line}");
        } else {
            assert!(
                line.contains(&format!("[default: {}]", f.default)),
                "{line}"
            );
        }
    }
}
