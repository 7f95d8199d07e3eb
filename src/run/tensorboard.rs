//! `--tensorboard DIR`: the run's curves as TensorBoard event files, written by a
//! [`RunObserver`] beside `progress.csv`.
//!
//! # Why hand-written
//!
//! The one Rust crate for this, `tensorboard-rs`, depends on the unmaintained `protobuf` 2 and
//! an old `image`, for what is 40 lines here: TensorBoard's own `Event` and `Summary` messages
//! (vendored `.proto` files under `proto/tensorboard/`, compiled by `build.rs` with prost like
//! the dm_env_rpc ones) in the TFRecord framing (each record: its length as a little-endian
//! u64, the masked CRC-32C of those 8 bytes, the bytes, their masked CRC-32C).
//!
//! # What is written
//!
//! One file `events.out.tfevents.<seconds>.<microseconds>.ara3c.<pid>` per training session:
//! first the `file_version` event (`brain.Event:2`), then one event per episode holding its
//! scalars. The step is counted in **episodes finished**, the unit of the progress bar and of
//! every `*_every` setting: episode `e` of `progress.csv` (0-based) is step `e + 1`, and an
//! evaluation taken once W episodes were finished (`evals.csv`'s `episode`) is step W, beside
//! the episode that completed them. Episodes finish out of order with several workers; they are
//! written in episode order (a record waits until those before it have arrived), so each curve
//! runs left to right.
//!
//! | tag | per | value |
//! |---|---|---|
//! | `episode/protagonist_return`, `episode/adversary_return` | episode | raw returns (as progress.csv) |
//! | `episode/moving_average` | episode | the moving average of the protagonist's return |
//! | `train/difficulty` | episode | D of the episode |
//! | `{agent}/actor_loss`, `{agent}/critic_loss`, `{agent}/entropy` | episode the agent learned in | means over its updates ([`LearnStats`]) |
//! | `time/steps_per_second` | episode | environment steps per second of this session so far |
//! | `eval/mean`, `eval/clean_mean` | evaluation (`eval_every`) | as evals.csv |
//!
//! # Resume
//!
//! A resumed session writes a new file whose second event is a `SessionLog` START at the step
//! of the first episode it trains again (checkpoint watermark W: step W + 1). TensorBoard then
//! drops every event of an earlier file at or past that step, what the first session wrote
//! after its last checkpoint, just as `progress.csv` drops those rows; the evaluation at W
//! stays, as it does in `evals.csv`.

use crate::algo::{EpisodeRecord, LearnStats, TrainState};
use crate::config::TrainConfig;
use crate::run::evaluation::EvalRecord;
use crate::run::observer::RunObserver;
use crate::run::Summary;
use anyhow::{anyhow, bail, Context, Result};
use prost::Message;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// TensorBoard's messages as generated from `proto/tensorboard/compat/proto/` (see `build.rs`).
#[allow(clippy::all, clippy::pedantic, missing_docs, rustdoc::all)]
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/tensorboard.rs"));
}

use proto::{event, summary, Event, SessionLog, Summary as TbSummary};

/// The CRC-32C of `bytes`, masked as TFRecord does (so that a CRC stored in data that is itself
/// checksummed does not look like a checksum of its own).
pub fn masked_crc32c(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

/// One TFRecord: length, its masked CRC, the data, its masked CRC.
pub fn tfrecord(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

fn now_seconds() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}

/// An event file being written.
pub struct EventWriter {
    path: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
    last_flush: Instant,
}

impl EventWriter {
    /// Creates `dir` if needed and a new event file in it, headed by the `file_version` event.
    pub fn create(dir: &Path) -> Result<Self> {
        if dir.exists() && !dir.is_dir() {
            return Err(anyhow!(
                "--tensorboard {}: it is a file, not a directory",
                dir.display()
            ));
        }
        std::fs::create_dir_all(dir).map_err(|e| {
            anyhow!(
                "--tensorboard {}: cannot create the directory ({e})",
                dir.display()
            )
        })?;
        let t = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .unwrap_or_default();
        // Seconds and microseconds first: TensorBoard reads a directory's files in name order.
        let name = format!(
            "events.out.tfevents.{:010}.{:06}.ara3c.{}",
            t.as_secs(),
            t.subsec_micros(),
            std::process::id()
        );
        // Never another session's file: a name taken (same microsecond and process) gets a suffix.
        let (mut path, mut n) = (dir.join(&name), 0);
        let file = loop {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(f) => break f,
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && n < 100 => {
                    n += 1;
                    path = dir.join(format!("{name}.{n}"));
                }
                Err(e) => bail!("--tensorboard: cannot create {} ({e})", path.display()),
            }
        };
        let mut w = EventWriter {
            path,
            file: std::io::BufWriter::new(file),
            last_flush: Instant::now(),
        };
        w.write(Event {
            wall_time: now_seconds(),
            step: 0,
            what: Some(event::What::FileVersion("brain.Event:2".into())),
            source_metadata: Some(proto::SourceMetadata {
                writer: format!("ara3c {}", env!("CARGO_PKG_VERSION")),
            }),
        })?;
        w.flush()?;
        Ok(w)
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Appends one event (buffered).
    pub fn write(&mut self, event: Event) -> Result<()> {
        self.file
            .write_all(&tfrecord(&event.encode_to_vec()))
            .with_context(|| format!("cannot write {}", self.path.display()))
    }

    /// Scalars `(tag, value)` at `step`, as one event.
    pub fn scalars(&mut self, step: i64, values: &[(&str, f64)]) -> Result<()> {
        let value = values
            .iter()
            .map(|&(tag, v)| summary::Value {
                tag: tag.to_string(),
                value: Some(summary::value::Value::SimpleValue(v as f32)),
                ..Default::default()
            })
            .collect();
        self.write(Event {
            wall_time: now_seconds(),
            step,
            what: Some(event::What::Summary(TbSummary { value })),
            source_metadata: None,
        })
    }

    /// Marks a restart at `step`: TensorBoard forgets the events of earlier files at or past it.
    pub fn session_start(&mut self, step: i64) -> Result<()> {
        self.write(Event {
            wall_time: now_seconds(),
            step,
            what: Some(event::What::SessionLog(SessionLog {
                status: proto::session_log::SessionStatus::Start as i32,
                ..Default::default()
            })),
            source_metadata: None,
        })
    }

    pub fn flush(&mut self) -> Result<()> {
        self.file
            .flush()
            .with_context(|| format!("cannot write {}", self.path.display()))?;
        self.last_flush = Instant::now();
        Ok(())
    }

    /// Flushes when the last flush is more than a second old, so that a TensorBoard watching
    /// the run sees it move without a write per episode.
    fn flush_now_and_then(&mut self) -> Result<()> {
        if self.last_flush.elapsed().as_secs_f64() >= 1.0 {
            self.flush()?;
        }
        Ok(())
    }
}

/// The observer: [`EventWriter`] fed by the run loop.
pub struct TensorBoard {
    dir: PathBuf,
    writer: Option<EventWriter>,
    /// Records that arrived before an earlier episode's: written once it has.
    pending: BTreeMap<usize, EpisodeRecord>,
    next_episode: usize,
    started: Instant,
    start_steps: u64,
}

impl TensorBoard {
    /// Writes into `dir` (created at the start of training).
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        TensorBoard {
            dir: dir.into(),
            writer: None,
            pending: BTreeMap::new(),
            next_episode: 0,
            started: Instant::now(),
            start_steps: 0,
        }
    }

    /// The event file of this session (once training started).
    pub fn path(&self) -> Option<&Path> {
        self.writer.as_ref().map(EventWriter::path)
    }

    fn writer(&mut self) -> Result<&mut EventWriter> {
        self.writer.as_mut().ok_or_else(|| {
            anyhow!("internal error: TensorBoard told of an episode before the start")
        })
    }

    fn write_record(&mut self, r: &EpisodeRecord) -> Result<()> {
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        let rate = (r.global_steps.saturating_sub(self.start_steps)) as f64 / secs;
        let mut values = vec![("episode/protagonist_return", r.protagonist_return)];
        if let Some(a) = r.adversary_return {
            values.push(("episode/adversary_return", a));
        }
        values.push(("episode/moving_average", r.moving_average));
        values.push(("train/difficulty", r.difficulty));
        let learning = |agent: &'static [&'static str; 3], s: Option<LearnStats>| {
            s.map(|s| {
                [
                    (agent[0], s.actor_loss),
                    (agent[1], s.critic_loss),
                    (agent[2], s.entropy),
                ]
            })
        };
        const P: [&str; 3] = [
            "protagonist/actor_loss",
            "protagonist/critic_loss",
            "protagonist/entropy",
        ];
        const A: [&str; 3] = [
            "adversary/actor_loss",
            "adversary/critic_loss",
            "adversary/entropy",
        ];
        values.extend(learning(&P, r.protagonist_learning).into_iter().flatten());
        values.extend(learning(&A, r.adversary_learning).into_iter().flatten());
        values.push(("time/steps_per_second", rate));
        let w = self.writer()?;
        w.scalars(r.episode as i64 + 1, &values)?;
        w.flush_now_and_then()
    }

    /// Writes every waiting record that has no earlier episode still missing (`all`: every
    /// waiting record, in order).
    fn drain(&mut self, all: bool) -> Result<()> {
        while let Some(entry) = self.pending.first_entry() {
            if !all && *entry.key() != self.next_episode {
                break;
            }
            let r = entry.remove();
            self.next_episode = r.episode + 1;
            self.write_record(&r)?;
        }
        Ok(())
    }
}

impl RunObserver for TensorBoard {
    fn on_start(&mut self, _cfg: &TrainConfig, state: &TrainState) -> Result<()> {
        let mut w = EventWriter::create(&self.dir)?;
        if state.next_episode > 0 {
            w.session_start(state.next_episode as i64 + 1)?;
            w.flush()?;
        }
        self.writer = Some(w);
        self.next_episode = state.next_episode;
        self.started = Instant::now();
        self.start_steps = state.global_steps;
        Ok(())
    }

    fn on_episode(&mut self, r: &EpisodeRecord) -> Result<()> {
        self.pending.insert(r.episode, r.clone());
        self.drain(false)
    }

    fn on_eval(&mut self, r: &EvalRecord) -> Result<()> {
        let w = self.writer()?;
        w.scalars(
            r.episode as i64,
            &[("eval/mean", r.mean), ("eval/clean_mean", r.clean_mean)],
        )
    }

    /// Every episode below the checkpoint's watermark has arrived by now, so all of them are
    /// written: flushed, they survive a crash that the checkpoint survives.
    fn on_checkpoint(&mut self, _state: &TrainState) -> Result<()> {
        self.writer()?.flush()
    }

    fn on_finish(&mut self, _summary: &Summary) -> Result<()> {
        self.drain(true)?;
        self.writer()?.flush()
    }
}

impl Drop for TensorBoard {
    /// A run that failed ends without `on_finish`: what was written still reaches the file.
    fn drop(&mut self) {
        if let Some(w) = self.writer.as_mut() {
            let _ = w.flush();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world;

    /// The events of a file, through the framing (checking both CRCs).
    fn read_events(path: &Path) -> Vec<Event> {
        let bytes = std::fs::read(path).unwrap();
        let (mut at, mut events) = (0, vec![]);
        while at < bytes.len() {
            let len_bytes = &bytes[at..at + 8];
            let len = u64::from_le_bytes(len_bytes.try_into().unwrap()) as usize;
            let crc = u32::from_le_bytes(bytes[at + 8..at + 12].try_into().unwrap());
            assert_eq!(crc, masked_crc32c(len_bytes));
            let data = &bytes[at + 12..at + 12 + len];
            let crc = u32::from_le_bytes(bytes[at + 12 + len..at + 16 + len].try_into().unwrap());
            assert_eq!(crc, masked_crc32c(data));
            events.push(Event::decode(data).unwrap());
            at += 16 + len;
        }
        events
    }

    fn record(episode: usize) -> EpisodeRecord {
        EpisodeRecord {
            episode,
            global_steps: 200 * (episode as u64 + 1),
            wall_seconds: 0.1,
            worker: episode % 2,
            steps: 200,
            protagonist_return: -(episode as f64),
            adversary_return: Some(episode as f64),
            moving_average: 0.0,
            difficulty: 0.2,
            protagonist_learning: None,
            adversary_learning: None,
        }
    }

    #[test]
    fn episodes_finished_out_of_order_are_written_in_order_and_a_resume_marks_its_start() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = TrainConfig::default();
        let spec = world::spec(&cfg.env, &cfg.physics).unwrap();
        let mut state = crate::algo::initial_state(&cfg, &spec);
        let mut tb = TensorBoard::new(dir.path());
        tb.on_start(&cfg, &state).unwrap();
        for e in [1, 0, 3, 2] {
            tb.on_episode(&record(e)).unwrap();
        }
        // Episode 5 arrives without 4 (a run stopped by an error): written at the end.
        tb.on_episode(&record(5)).unwrap();
        tb.on_finish(
            &serde_json::from_value(serde_json::json!({
                "ara3c_version": "", "algo": "", "env": "", "seed": 0, "workers": 2,
                "episodes_finished": 6, "episodes_planned": 6, "global_steps": 0,
                "wall_seconds": 0.0, "steps_per_second": 0.0, "final_moving_average": null,
                "last_100_mean_return": null, "interrupted": false
            }))
            .unwrap(),
        )
        .unwrap();
        let events = read_events(tb.path().unwrap());
        assert_eq!(
            events[0].what,
            Some(event::What::FileVersion("brain.Event:2".into()))
        );
        let steps: Vec<i64> = events[1..].iter().map(|e| e.step).collect();
        assert_eq!(steps, [1, 2, 3, 4, 6]);
        let Some(event::What::Summary(s)) = &events[2].what else {
            panic!("{:?}", events[2]);
        };
        assert_eq!(s.value[0].tag, "episode/protagonist_return");
        assert_eq!(
            s.value[0].value,
            Some(summary::value::Value::SimpleValue(-1.0))
        );
        // Agents that did not learn in an episode have no losses in it.
        assert!(s.value.iter().all(|v| !v.tag.contains("loss")));

        // A resumed session: a new file, START at the first re-trained episode's step.
        state.next_episode = 4;
        let mut tb2 = TensorBoard::new(dir.path());
        tb2.on_start(&cfg, &state).unwrap();
        assert_ne!(tb2.path(), tb.path());
        tb2.on_episode(&record(4)).unwrap();
        tb2.on_checkpoint(&state).unwrap();
        let events = read_events(tb2.path().unwrap());
        let Some(event::What::SessionLog(log)) = &events[1].what else {
            panic!("{:?}", events[1]);
        };
        assert_eq!(
            (log.status, events[1].step),
            (proto::session_log::SessionStatus::Start as i32, 5)
        );
        assert_eq!(events[2].step, 5);
    }
}
