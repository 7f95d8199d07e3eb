//! A training run under test: `ara3c train` in the background with its standard error
//! watched line by line, and what its run directory has booked so far (for tests that kill
//! the environment under a run: `remote.rs`, `rig_cli.rs`).

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The episode column of `progress.csv`.
pub fn progress_episodes(dir: &Path) -> Vec<usize> {
    std::fs::read_to_string(dir.join("progress.csv"))
        .unwrap_or_default()
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next()?.parse().ok())
        .collect()
}

pub type Lines = std::sync::Arc<std::sync::Mutex<Vec<String>>>;

/// `ara3c train` against `url` into `dir` in the background; its standard error lines are
/// collected as they come (`lines`) and returned whole by the thread.
pub fn train_in_background(
    url: &str,
    dir: &Path,
    extra: &[&str],
) -> (Child, std::thread::JoinHandle<String>) {
    train_watched(url, dir, extra, Lines::default())
}

pub fn train_watched(
    url: &str,
    dir: &Path,
    extra: &[&str],
    lines: Lines,
) -> (Child, std::thread::JoinHandle<String>) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_ara3c"))
        .args(["train", "--algo", "a3c", "--quiet", "--env", url, "--out"])
        .arg(dir)
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let collect = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            all.push_str(&line);
            all.push('\n');
            lines.lock().unwrap().push(line);
        }
        all
    });
    (child, collect)
}

/// Waits until the run in `dir` has booked at least `n` episodes (or `child` has exited).
pub fn wait_for_episodes(dir: &Path, n: usize, child: &mut Child) {
    let deadline = Instant::now() + Duration::from_secs(120);
    while progress_episodes(dir).len() < n {
        assert_running(dir, child);
        assert!(Instant::now() < deadline, "training made no progress");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Panics, saying how it ended and what it had booked, when `child` has exited.
fn assert_running(dir: &Path, child: &mut Child) {
    if let Some(status) = child.try_wait().unwrap() {
        panic!(
            "training ended early ({status}) after booking {} episodes",
            progress_episodes(dir).len()
        );
    }
}

/// How many of `lines` contain `needle`.
pub fn count(lines: &Lines, needle: &str) -> usize {
    lines
        .lock()
        .unwrap()
        .iter()
        .filter(|l| l.contains(needle))
        .count()
}

/// Kills the environment under the run in `dir` ten times: after the run has booked `ahead`
/// episodes, `restart` kills the environment and starts it again on the same port; then this
/// waits until the run has noticed (a `reconnecting in` warning in `lines`) and booked `ahead`
/// more episodes (so it is connected to the new one), and again.
pub fn kill_ten_times(
    dir: &Path,
    child: &mut Child,
    lines: &Lines,
    episodes: usize,
    ahead: usize,
    mut restart: impl FnMut(),
) {
    let warned = || count(lines, "reconnecting in");
    wait_for_episodes(dir, ahead, child);
    for _ in 0..10 {
        let seen = warned();
        restart();
        let deadline = Instant::now() + Duration::from_secs(60);
        while warned() == seen {
            assert_running(dir, child);
            assert!(Instant::now() < deadline, "the run never noticed the kill");
            std::thread::sleep(Duration::from_millis(5));
        }
        let booked = progress_episodes(dir).len();
        wait_for_episodes(dir, (booked + ahead).min(episodes), child);
    }
}

/// Asserts that the finished run in `dir` booked every one of its `episodes` once and
/// complete (`steps` each; the discarded ones nowhere); returns its summary.json.
pub fn assert_every_episode_booked_once(
    dir: &Path,
    episodes: usize,
    steps: usize,
) -> serde_json::Value {
    let mut booked = progress_episodes(dir);
    booked.sort();
    assert_eq!(booked, (0..episodes).collect::<Vec<_>>());
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["episodes_finished"], episodes);
    assert_eq!(summary["global_steps"], episodes * steps);
    assert_eq!(summary["interrupted"], false);
    summary
}
