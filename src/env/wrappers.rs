//! Perturbation wrappers: each one is an [`Env`] around another `Env`, in the spirit of
//! Gymnasium's wrappers, and they compose in any order ([`super::perturb::Perturbations::wrap`]
//! picks the order the config means).
//!
//! Why wrappers: noise, delays and a push from outside are not any one system's physics, so
//! writing them once here gives them to every environment (and keeps the pendulum's reference
//! formulas free of them). Each wrapper holds fixed buffers sized at construction, so a step
//! allocates nothing, and each changes its own state only after the inner step succeeded, so an
//! error (a bad action, a step after the end, a lost connection) leaves everything as it was.
//!
//! Random streams: a noise wrapper reseeds its own generator from the seed passed to `reset`
//! (on its own ChaCha stream, apart from the environment's), so one-worker training and
//! evaluation stay reproducible; `reset(None)` continues the stream, as Gymnasium does.

use super::impact::Impact;
use super::{check_action, Env, EnvError, EnvSpec, Step};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// The ChaCha stream of each noise wrapper (the environments use stream 0).
const OBS_NOISE_STREAM: u64 = 0x0b5;
const ACTUATOR_NOISE_STREAM: u64 = 0xac7;

fn seeded(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

fn check_std(name: &str, std: f64) -> Result<(), EnvError> {
    if std.is_finite() && std >= 0.0 {
        Ok(())
    } else {
        Err(EnvError::InvalidPerturbation {
            name: name.into(),
            reason: format!("must be zero or positive, got {std}"),
        })
    }
}

/// The `Env` methods a wrapper hands to the environment it wraps unchanged, written once.
macro_rules! forward_to_inner {
    ($($method:ident),+ $(,)?) => { $( forward_to_inner!(@ $method); )+ };
    (@ spec) => {
        fn spec(&self) -> &EnvSpec {
            self.inner.spec()
        }
    };
    (@ state) => {
        fn state(&self) -> Vec<f64> {
            self.inner.state()
        }
        fn measured_state(&self) -> Vec<f64> {
            self.inner.measured_state()
        }
    };
    (@ set_difficulty) => {
        fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
            self.inner.set_difficulty(difficulty)
        }
    };
    (@ set_external_force) => {
        fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
            self.inner.set_external_force(force)
        }
    };
}

/// Gaussian noise of standard deviation `std` on every observation value (a noisy sensor).
pub struct ObsNoise {
    inner: Box<dyn Env>,
    std: f64,
    rng: ChaCha8Rng,
    obs: Vec<f64>,
}

impl ObsNoise {
    pub fn new(inner: Box<dyn Env>, std: f64) -> Result<Self, EnvError> {
        check_std("obs_noise", std)?;
        let obs = vec![0.0; inner.spec().obs_dim];
        Ok(ObsNoise {
            inner,
            std,
            rng: seeded(0, OBS_NOISE_STREAM),
            obs,
        })
    }

    fn noisy(obs: &mut [f64], clean: &[f64], std: f64, rng: &mut ChaCha8Rng) {
        for (o, &x) in obs.iter_mut().zip(clean) {
            let z: f64 = rng.sample(StandardNormal);
            *o = x + std * z;
        }
    }
}

impl Env for ObsNoise {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        let clean = self.inner.reset(seed)?;
        if let Some(seed) = seed {
            self.rng = seeded(seed, OBS_NOISE_STREAM);
        }
        Self::noisy(&mut self.obs, clean, self.std, &mut self.rng);
        Ok(&self.obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        let step = self.inner.step(protagonist, adversary)?;
        Self::noisy(&mut self.obs, step.obs, self.std, &mut self.rng);
        Ok(Step {
            obs: &self.obs,
            ..step
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        let clean = self.inner.set_state(state)?;
        Self::noisy(&mut self.obs, clean, self.std, &mut self.rng);
        Ok(&self.obs)
    }
}

/// Gaussian noise of standard deviation `std` on every protagonist action value, before the
/// environment clips it (an imprecise motor). The applied action the step reports includes it.
pub struct ActuatorNoise {
    inner: Box<dyn Env>,
    std: f64,
    rng: ChaCha8Rng,
    action: Vec<f64>,
}

impl ActuatorNoise {
    pub fn new(inner: Box<dyn Env>, std: f64) -> Result<Self, EnvError> {
        check_std("actuator_noise", std)?;
        let action = vec![0.0; inner.spec().action_dim];
        Ok(ActuatorNoise {
            inner,
            std,
            rng: seeded(0, ACTUATOR_NOISE_STREAM),
            action,
        })
    }
}

impl Env for ActuatorNoise {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = seeded(seed, ACTUATOR_NOISE_STREAM);
        }
        self.inner.reset(seed)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_action("protagonist", protagonist, self.action.len())?;
        // The draw is undone when the inner step fails, so an error changes nothing.
        let before = self.rng.clone();
        for (a, &p) in self.action.iter_mut().zip(protagonist) {
            let z: f64 = self.rng.sample(StandardNormal);
            *a = p + self.std * z;
        }
        match self.inner.step(&self.action, adversary) {
            Ok(step) => Ok(step),
            Err(e) => {
                self.rng = before;
                Err(e)
            }
        }
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.inner.set_state(state)
    }
}

/// The motor delivers `gain` × the protagonist's command (a weakened or miscalibrated actuator:
/// 0.8 = the motor gives 80 % of what is asked), before the environment clips it. The applied
/// action the step reports is the scaled one. Deterministic, so it needs no random stream.
pub struct ActuatorGain {
    inner: Box<dyn Env>,
    gain: f64,
    action: Vec<f64>,
}

impl ActuatorGain {
    pub fn new(inner: Box<dyn Env>, gain: f64) -> Result<Self, EnvError> {
        check_std("actuator_gain", gain)?;
        let action = vec![0.0; inner.spec().action_dim];
        Ok(ActuatorGain {
            inner,
            gain,
            action,
        })
    }
}

impl Env for ActuatorGain {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.inner.reset(seed)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_action("protagonist", protagonist, self.action.len())?;
        for (a, &p) in self.action.iter_mut().zip(protagonist) {
            *a = self.gain * p;
        }
        self.inner.step(&self.action, adversary)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.inner.set_state(state)
    }
}

/// An external force `impact.force` on the steps of `impact` (counted from the reset), through
/// [`Env::set_external_force`]: it bypasses the actuator, so it is neither clipped nor in the
/// action cost. An environment that takes no external force refuses the wrapper when it is built.
pub struct ImpactForce {
    inner: Box<dyn Env>,
    impact: Impact,
    /// Steps taken in this episode.
    steps: usize,
}

impl ImpactForce {
    pub fn new(mut inner: Box<dyn Env>, impact: Impact) -> Result<Self, EnvError> {
        if !impact.force.is_finite() {
            return Err(EnvError::InvalidPerturbation {
                name: "impact".into(),
                reason: format!("the force must be finite numbers, got {}", impact.force),
            });
        }
        // Asks now, so that an environment without external forces, or with another number of
        // them, fails before an episode.
        match inner.set_external_force(impact.force.zero().as_slice()) {
            Err(EnvError::ActionLength { expected, got, .. }) => {
                return Err(EnvError::InvalidPerturbation {
                    name: "impact".into(),
                    reason: format!(
                        "`{impact}` has {got} value(s), but {} takes an external force of {expected} ({})",
                        inner.spec().name,
                        if expected == 1 { "e.g. 6@100:5".to_string() } else { format!("e.g. {}@100:5", vec!["0"; expected].join(",")) }
                    ),
                });
            }
            other => other?,
        }
        Ok(ImpactForce {
            inner,
            impact,
            steps: 0,
        })
    }
}

impl Env for ImpactForce {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.steps = 0;
        self.inner.reset(seed)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        let force = if self.impact.active(self.steps) {
            self.impact.force
        } else {
            self.impact.force.zero()
        };
        self.inner.set_external_force(force.as_slice())?;
        let step = self.inner.step(protagonist, adversary)?;
        self.steps += 1;
        Ok(step)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.steps = 0;
        self.inner.set_state(state)
    }
}

/// The agent sees the observation of `k` steps ago. Like Gymnasium's delay wrappers, the first
/// `k` steps of an episode see the reset observation (there is nothing older). Reward and the
/// end flags are the current step's: the delay is the sensor's, not the task's.
pub struct ObsDelay {
    inner: Box<dyn Env>,
    k: usize,
    /// `k + 1` observations, oldest at `(newest + 1) % (k + 1)`.
    history: Vec<f64>,
    newest: usize,
}

impl ObsDelay {
    pub fn new(inner: Box<dyn Env>, k: usize) -> Self {
        let dim = inner.spec().obs_dim;
        ObsDelay {
            inner,
            k,
            history: vec![0.0; dim * (k + 1)],
            newest: 0,
        }
    }

    fn dim(&self) -> usize {
        self.history.len() / (self.k + 1)
    }
}

/// Fills every slot of `history` with `obs`.
fn fill(history: &mut [f64], obs: &[f64]) {
    if obs.is_empty() {
        return;
    }
    for slot in history.chunks_exact_mut(obs.len()) {
        slot.copy_from_slice(obs);
    }
}

impl Env for ObsDelay {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        let obs = self.inner.reset(seed)?;
        fill(&mut self.history, obs);
        self.newest = 0;
        Ok(obs)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        let dim = self.dim();
        let slots = self.k + 1;
        let step = self.inner.step(protagonist, adversary)?;
        self.newest = (self.newest + 1) % slots;
        let at = self.newest * dim;
        self.history[at..at + dim].copy_from_slice(&step.obs[..dim]);
        let oldest = (self.newest + 1) % slots * dim;
        Ok(Step {
            obs: &self.history[oldest..oldest + dim],
            ..step
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        let obs = self.inner.set_state(state)?;
        fill(&mut self.history, obs);
        self.newest = 0;
        Ok(obs)
    }
}

/// The protagonist's action reaches the system `k` steps late (a slow link to the motor). The
/// first `k` steps of an episode apply a zero action, as a motor that has received no command
/// yet. The adversary is not delayed: it is a push from outside, not the agent's command.
pub struct ActionDelay {
    inner: Box<dyn Env>,
    /// `k` queued actions; `next` is the oldest, applied now and then replaced.
    queue: Vec<f64>,
    next: usize,
    k: usize,
    /// The action applied this step (copied out of the queue before it is replaced).
    out: Vec<f64>,
}

impl ActionDelay {
    pub fn new(inner: Box<dyn Env>, k: usize) -> Self {
        let dim = inner.spec().action_dim;
        ActionDelay {
            inner,
            queue: vec![0.0; dim * k],
            next: 0,
            k,
            out: vec![0.0; dim],
        }
    }

    fn clear(&mut self) {
        self.queue.iter_mut().for_each(|a| *a = 0.0);
        self.next = 0;
    }
}

impl Env for ActionDelay {
    forward_to_inner!(spec, state, set_difficulty, set_external_force);

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        self.clear();
        self.inner.reset(seed)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        let dim = self.out.len();
        // Checked now: a bad action must be refused when given, not k steps later.
        check_action("protagonist", protagonist, dim)?;
        if self.k == 0 {
            return self.inner.step(protagonist, adversary);
        }
        let at = self.next * dim;
        self.out.copy_from_slice(&self.queue[at..at + dim]);
        let step = self.inner.step(&self.out, adversary)?;
        self.queue[at..at + dim].copy_from_slice(protagonist);
        self.next = (self.next + 1) % self.k;
        Ok(step)
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.clear();
        self.inner.set_state(state)
    }
}

/// The spec of `spec`'s environment seen through [`ObsHistory`] with `k` observations.
pub fn stacked_spec(spec: &EnvSpec, k: usize) -> EnvSpec {
    let mut s = spec.clone();
    s.obs_dim *= k.max(1);
    s
}

/// The agent sees the last `k` observations stacked, newest first: `[o_t, o_{t-1}, …,
/// o_{t-k+1}]` (`k × obs_dim` values). At an episode's start every slot holds the first
/// observation (there is nothing older), as Gymnasium's `FrameStackObservation` pads.
///
/// How it works / source: a policy with a short memory can infer the dynamics it is in, which
/// is what makes domain randomisation pay (Peng et al. 2018 use a recurrent policy; stacked
/// frames are the feed-forward form, as in DQN's frame stacking). Training (`obs_history = k`)
/// and evaluation (the policy file's `obs_history`) both wrap the environment in it.
pub struct ObsHistory {
    inner: Box<dyn Env>,
    k: usize,
    spec: EnvSpec,
    stack: Vec<f64>,
}

impl ObsHistory {
    pub fn new(inner: Box<dyn Env>, k: usize) -> Self {
        let k = k.max(1);
        let spec = stacked_spec(inner.spec(), k);
        ObsHistory {
            stack: vec![0.0; spec.obs_dim],
            inner,
            k,
            spec,
        }
    }
}

impl Env for ObsHistory {
    forward_to_inner!(state, set_external_force);

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        let obs = self.inner.reset(seed)?;
        fill(&mut self.stack, obs);
        Ok(&self.stack)
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        let dim = self.stack.len() / self.k;
        let step = self.inner.step(protagonist, adversary)?;
        self.stack.copy_within(..dim * (self.k - 1), dim);
        self.stack[..dim].copy_from_slice(&step.obs[..dim]);
        Ok(Step {
            obs: &self.stack,
            ..step
        })
    }

    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        let obs = self.inner.set_state(state)?;
        fill(&mut self.stack, obs);
        Ok(&self.stack)
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        self.inner.set_difficulty(difficulty)?;
        // The adversary's bound lives in the spec.
        self.spec.adversary_bound = self.inner.spec().adversary_bound;
        Ok(())
    }
}
