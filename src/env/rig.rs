//! `rig-v0`: one pendulum of the paper's dual-pendulum rig, as its controller sees it.
//!
//! The paper's hardware (section 4.4, `../shared/PAPER.md`) is two independent pendulums, each
//! a 0.5 m aluminium rod on an axis driven by two Maxon DC motors (one the protagonist's, one the
//! adversary's) in current mode through EPOS2 drives, controlled over ROS at 30 Hz. This model is
//! what a user without the rig develops against, and what the twin serves: a policy trained on
//! `pendulum-v0` meets here the things the real rig adds — a weaker actuator (the motor cannot
//! lift the rod directly), friction of two motors, one control period of latency, an encoder of
//! 2000 counts per revolution with the velocity differenced from it, the controller's speed
//! soft-limit, a clog on the rod's end, and motors that overheat.
//!
//! # The step, in the order the authors' controller (`src/controller.cpp` of guzhaoyuan/epos2)
//! does it
//! 1. The reward is the cost of the state measured at the start of the step and of the requested
//!    action: `r = −(θ_m² + velocity_cost·v_m² + action_cost·a²)`, θ_m the encoder angle
//!    normalised to [−π, π], v_m the clipped velocity estimate (the code's `0.01`).
//! 2. Speed soft-limit: when the unclipped velocity estimate `v` exceeds `max_speed` in size,
//!    the command is scaled by `max_speed/|v|` (`soft_limit = "scale"`), or by `max_speed/v` as
//!    the code literally does (`"original"`, which also reverses the command at large negative
//!    speeds). Then the action is clipped to ±`max_action` and becomes
//!    `ma_per_unit`·a milliampere (±2 ↦ ±3000 mA).
//! 3. Latency: the current commanded now flows during the *next* control period
//!    (`latency_steps = 1`: the code reads the encoder, answers, sleeps to the next 33 ms tick and
//!    only then writes the current). The current flowing now is the one commanded before.
//! 4. The rod moves for `dt` under the motors' torque `k_t·N·(i_p + i_a)`, gravity, the viscous
//!    and Coulomb friction of *both* motors (the adversary's motor turns with the axis even at zero
//!    current) and any impact, integrated in `substeps` semi-implicit Euler steps with a
//!    stick-slip treatment of Coulomb friction (the rod stops instead of chattering at rest).
//! 5. The encoder is read: `count = round(θ/Δ)`, Δ = 2π/`encoder_counts`; the observation is
//!    `[cos θ_m, sin θ_m, v_m]` with `v = (count − count_before)·Δ/dt` and `v_m = clip(v, ±max_speed)`.
//!
//! The state ([`Env::state`]) is the true `[θ, θ̇]` (θ = 0 upright, not wrapped) and
//! `motor_heat`, the larger of the two motors' used fraction of the thermal budget.
//!
//! # Thermal budget
//! The paper's motors overheat after about 30 minutes of continuous use. Each motor accumulates
//! `(i/thermal_current_ma)²·dt/thermal_limit_s` per step; at `reset`, a motor at or over 1 makes
//! the rig pause for `cooldown_s` before the episode (the budget is then refilled). In simulation
//! the pause costs no wall time; [`Rig::thermal`] reports it (`pause_s` of the last reset, the
//! number of pauses, the rig time used) so that a twin or a real rig driver can honour it — sleep,
//! or refuse to drive — instead of burning the motors. `thermal_limit_s = 0` turns it off.
//!
//! # Parameters and their sources
//! Every field of [`RigConfig`] says where its default comes from: [paper] (section 4.4),
//! [code] (the authors' rig controller), or [assumption] (what the paper does not give, chosen
//! and documented here and in `docs/rig.md`; `ara3c rig calibrate` fits the uncertain ones to a
//! log of the real rig).

use super::invalid_parameter as invalid;
use super::params::EnvParams;
use super::pendulum::angle_normalize;
use super::EnvEntry;
use super::{
    check_action, check_difficulty, check_step, names, ActionBox, Env, EnvError, EnvSpec, Step,
};
use crate::checks;
use crate::fields::{Field, Kind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

/// The registered name.
pub const NAME: &str = "rig-v0";

/// The longest latency the model keeps (control periods).
pub const MAX_LATENCY: usize = 8;

/// How the controller keeps the speed down.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SoftLimit {
    /// Above the limit the command is scaled by `max_speed/|v|` (the code's intent).
    #[default]
    Scale,
    /// Above the limit the command is scaled by `max_speed/v`, as the code literally does: at
    /// large negative speeds this reverses the command.
    Original,
}

kebab_enum_text!(SoftLimit { Scale = "scale", Original = "original" });

/// The rig's parameters (`[physics]` when `env = "rig-v0"`). Sources in brackets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RigConfig {
    /// A TOML file of rig parameters (e.g. written by `ara3c rig calibrate`), read first; the
    /// other parameters given override it. Empty: none.
    pub params_file: String,
    /// Gravity (m/s²). [assumption: standard gravity 9.81]
    pub g: f64,
    /// Rod mass (kg). [paper: 271 g]
    pub rod_mass: f64,
    /// Rod length (m), pivot at one end. [paper: 500 mm]
    pub rod_length: f64,
    /// Rod moment of inertia about its centre of mass (kg·m²). [paper: 5.659·10⁶ g·mm²]
    pub rod_inertia: f64,
    /// Clog: a point mass at the rod's end (kg). [paper, figure 5: 20–80 g; default none]
    #[serde(alias = "clog")]
    pub end_mass: f64,
    /// Motor torque constant (N·m/A). [assumption: 30.2 mN·m/A, a Maxon RE 40 (24 V); the paper
    /// names Maxon DC motors but not the model]
    pub torque_constant: f64,
    /// Gear ratio between each motor and the axis. [assumption: 2, chosen with the torque constant
    /// so that the torque at 3 A (0.18 N·m) is 27 % of the rod's largest gravity torque
    /// (0.66 N·m): the motor cannot lift the rod directly, and even the fastest energy pump
    /// reverses at least three times before the rod is up, as the paper reports; a test checks
    /// both (at ratio 2.5 or more the pump needs only two reversals)]
    pub gear_ratio: f64,
    /// Rotor inertia of each motor at the motor shaft (kg·m²); the axis sees N² times it, twice.
    /// [assumption: 142 g·cm², Maxon RE 40]
    pub rotor_inertia: f64,
    /// Viscous friction of each motor at the axis (N·m·s/rad); both motors count.
    /// [assumption: 5·10⁻⁴]
    pub motor_damping: f64,
    /// Coulomb friction of each motor at the axis (N·m); both motors count. [assumption: 8 mN·m,
    /// an RE 40's no-load torque (70 mA × k_t ≈ 2 mN·m) through the gear, doubled for the gear's
    /// and bearings' losses]
    pub motor_friction: f64,
    /// Control period (s). [paper: 30 Hz; code: a 33 ms loop]
    pub dt: f64,
    /// Integration substeps per control period. [assumption: 20, 1.7 ms]
    pub substeps: usize,
    /// Actuation latency in control periods. [code: the current is written at the next tick]
    pub latency_steps: usize,
    /// Encoder counts per revolution. [paper, code: 2000]
    pub encoder_counts: usize,
    /// Protagonist action bound. [paper, code: ±2]
    pub max_action: f64,
    /// Current per action unit (mA). [code: 1500, so ±2 ↦ ±3000 mA; paper: ±3000 mA]
    pub ma_per_unit: f64,
    /// Speed limit of the controller (rad/s); the velocity estimate is clipped to it.
    /// [code: ±10 rad/s]
    pub max_speed: f64,
    /// How the controller enforces the speed limit: scale | original. [code: original; default
    /// scale, its intent without the sign reversal]
    pub soft_limit: SoftLimit,
    /// Weight of θ̇² in the cost. [code: 0.01; the simulation's was 0.1]
    pub velocity_cost: f64,
    /// Weight of a² in the cost. [code: 0.001]
    pub action_cost: f64,
    /// Episode length (steps). [code: rig fine-tuning used 250]
    pub time_limit: usize,
    /// Initial θ drawn uniformly from this range (rad, 0 = upright). [code: the reset waits until
    /// the rod rests at the bottom; assumption: Coulomb friction holds it within ±0.02 rad]
    pub init_theta: [f64; 2],
    /// Initial θ̇ drawn uniformly from this range (rad/s). [code: at rest]
    pub init_thetadot: [f64; 2],
    /// Continuous use at `thermal_current_ma` before a motor overheats (s); 0 = no budget.
    /// [paper: about 30 minutes]
    pub thermal_limit_s: f64,
    /// The RMS current that "continuous use" means (mA). [assumption: 1500, half the maximum]
    pub thermal_current_ma: f64,
    /// How long the rig pauses to cool down once a motor's budget is spent (s).
    /// [assumption: 10 minutes]
    pub cooldown_s: f64,
}

impl Default for RigConfig {
    fn default() -> Self {
        RigConfig {
            params_file: String::new(),
            g: 9.81,
            rod_mass: 0.271,
            rod_length: 0.5,
            rod_inertia: 5.659e-3,
            end_mass: 0.0,
            torque_constant: 0.0302,
            gear_ratio: 2.0,
            rotor_inertia: 1.42e-5,
            motor_damping: 5e-4,
            motor_friction: 8e-3,
            dt: 1.0 / 30.0,
            substeps: 20,
            latency_steps: 1,
            encoder_counts: 2000,
            max_action: 2.0,
            ma_per_unit: 1500.0,
            max_speed: 10.0,
            soft_limit: SoftLimit::Scale,
            velocity_cost: 0.01,
            action_cost: 0.001,
            time_limit: 250,
            init_theta: [PI - 0.02, PI + 0.02],
            init_thetadot: [0.0, 0.0],
            thermal_limit_s: 1800.0,
            thermal_current_ma: 1500.0,
            cooldown_s: 600.0,
        }
    }
}

impl RigConfig {
    /// The parameter table: one line per field, with its source.
    pub fn fields() -> Vec<Field> {
        let d = RigConfig::default();
        let range = |[lo, hi]: [f64; 2]| format!("{lo},{hi}");
        vec![
            Field::new("params_file", Kind::Text, "", "rig-v0: TOML file of rig parameters (e.g. from `ara3c rig calibrate`), read first"),
            Field::new("g", Kind::Float, d.g, "gravity (m/s^2)"),
            Field::new("rod_mass", Kind::Float, d.rod_mass, "rig-v0: rod mass (kg) [paper: 0.271]"),
            Field::new("rod_length", Kind::Float, d.rod_length, "rig-v0: rod length, pivot at one end (m) [paper: 0.5]"),
            Field::new("rod_inertia", Kind::Float, d.rod_inertia, "rig-v0: rod inertia about its centre of mass (kg m^2) [paper: 5.659e-3]"),
            Field::new("end_mass", Kind::Float, d.end_mass, "point mass at the rod's end (kg), the paper's clog"),
            Field::new("torque_constant", Kind::Float, d.torque_constant, "rig-v0: motor torque constant (N m/A) [assumption: Maxon RE 40]"),
            Field::new("gear_ratio", Kind::Float, d.gear_ratio, "rig-v0: gear ratio motor:axis [assumption: 2, so the motor cannot lift the rod]"),
            Field::new("rotor_inertia", Kind::Float, d.rotor_inertia, "rig-v0: rotor inertia of each motor at its shaft (kg m^2) [assumption]"),
            Field::new("motor_damping", Kind::Float, d.motor_damping, "rig-v0: viscous friction of each of the two motors (N m s/rad) [assumption]"),
            Field::new("motor_friction", Kind::Float, d.motor_friction, "rig-v0: Coulomb friction of each of the two motors (N m) [assumption]"),
            Field::new("dt", Kind::Float, d.dt, "integration step (s)"),
            Field::new("substeps", Kind::Int, d.substeps, "rig-v0: integration substeps per control period"),
            Field::new("latency_steps", Kind::Int, d.latency_steps, "rig-v0: actuation latency (control periods) [code: 1]"),
            Field::new("encoder_counts", Kind::Int, d.encoder_counts, "rig-v0: encoder counts per revolution [paper: 2000]"),
            Field::new("max_action", Kind::Float, d.max_action, "rig-v0: protagonist action bound [paper: 2]"),
            Field::new("ma_per_unit", Kind::Float, d.ma_per_unit, "rig-v0: motor current per action unit (mA) [code: 1500]"),
            Field::new("max_speed", Kind::Float, d.max_speed, "speed limit (rad/s)"),
            Field::new("soft_limit", Kind::Text, d.soft_limit, "rig-v0: speed soft-limit: scale (command x max/|v|) | original (the code's max/v)"),
            Field::new("velocity_cost", Kind::Float, d.velocity_cost, "rig-v0: weight of thetadot^2 in the cost [code: 0.01]"),
            Field::new("action_cost", Kind::Float, d.action_cost, "weight of the squared force in the cost"),
            Field::new("time_limit", Kind::Int, d.time_limit, "steps before truncation"),
            Field::new("init_theta", Kind::Range, range(d.init_theta), "reset range of theta, LOW,HIGH (0 = upright)"),
            Field::new("init_thetadot", Kind::Range, range(d.init_thetadot), "reset range of theta-dot, LOW,HIGH"),
            Field::new("thermal_limit_s", Kind::Float, d.thermal_limit_s, "rig-v0: seconds of continuous use before a motor overheats, 0 = off [paper: ~1800]"),
            Field::new("thermal_current_ma", Kind::Float, d.thermal_current_ma, "rig-v0: the RMS current of continuous use (mA) [assumption]"),
            Field::new("cooldown_s", Kind::Float, d.cooldown_s, "rig-v0: cool-down pause once a motor's budget is spent (s) [assumption]"),
        ]
    }

    /// Checks every parameter; the error names the first invalid one.
    pub fn validate(&self) -> Result<(), EnvError> {
        let positive = [
            ("g", self.g),
            ("rod_mass", self.rod_mass),
            ("rod_length", self.rod_length),
            ("torque_constant", self.torque_constant),
            ("gear_ratio", self.gear_ratio),
            ("dt", self.dt),
            ("max_action", self.max_action),
            ("ma_per_unit", self.ma_per_unit),
            ("max_speed", self.max_speed),
            ("thermal_current_ma", self.thermal_current_ma),
        ];
        if let Some((name, why)) = checks::first_not_positive(&positive) {
            return Err(invalid(name, why));
        }
        let non_negative = [
            ("rod_inertia", self.rod_inertia),
            ("end_mass", self.end_mass),
            ("rotor_inertia", self.rotor_inertia),
            ("motor_damping", self.motor_damping),
            ("motor_friction", self.motor_friction),
            ("velocity_cost", self.velocity_cost),
            ("action_cost", self.action_cost),
            ("thermal_limit_s", self.thermal_limit_s),
            ("cooldown_s", self.cooldown_s),
        ];
        if let Some((name, why)) = checks::first_negative(&non_negative) {
            return Err(invalid(name, why));
        }
        if self.time_limit == 0 {
            return Err(invalid("time_limit", "must be at least 1 step"));
        }
        if !(1..=10_000).contains(&self.substeps) {
            return Err(invalid(
                "substeps",
                format!("must be 1..=10000, got {}", self.substeps),
            ));
        }
        if self.latency_steps > MAX_LATENCY {
            return Err(invalid(
                "latency_steps",
                format!(
                    "at most {MAX_LATENCY} control periods, got {}",
                    self.latency_steps
                ),
            ));
        }
        if !(4..=100_000_000).contains(&self.encoder_counts) {
            return Err(invalid(
                "encoder_counts",
                format!(
                    "must be 4..=100000000 counts per revolution, got {}",
                    self.encoder_counts
                ),
            ));
        }
        for (name, [lo, hi]) in [
            ("init_theta", self.init_theta),
            ("init_thetadot", self.init_thetadot),
        ] {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(invalid(
                    name,
                    format!(
                        "must be a finite range [low, high] with low <= high, got [{lo}, {hi}]"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Reads the rig's parameters: the `params_file` (if named) first, the other keys over it;
    /// validated.
    pub fn from_params(params: &EnvParams) -> Result<Self, EnvError> {
        let mut merged = EnvParams::new();
        if let Some(path) = params.get("params_file") {
            let path = path
                .as_str()
                .ok_or_else(|| invalid("params_file", "must be a path (text)"))?;
            if !path.is_empty() {
                let text = std::fs::read_to_string(path)
                    .map_err(|e| invalid("params_file", format!("cannot read {path}: {e}")))?;
                let mut table: toml::Table = toml::from_str(&text).map_err(|e| {
                    invalid("params_file", format!("{path}: {}", e.message().trim()))
                })?;
                // A file written for a config (`[physics]` table) works too.
                if let Some(toml::Value::Table(p)) = table.remove("physics") {
                    table = p;
                }
                if table.contains_key("params_file") {
                    return Err(invalid(
                        "params_file",
                        format!("{path} names another params_file: files do not nest"),
                    ));
                }
                merged.merge(table);
            }
        }
        merged.merge(params.0.clone());
        let cfg: RigConfig = merged.parse(NAME, &Self::fields(), &["clog"])?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The spec of the rig with these parameters.
    pub fn spec(&self) -> EnvSpec {
        EnvSpec {
            name: NAME.into(),
            obs_dim: 3,
            action_dim: 1,
            adversary_dim: 1,
            action: ActionBox::symmetric(self.max_action, 1),
            adversary_bound: 0.0,
            time_limit: self.time_limit,
            seconds_per_step: Some(self.dt),
            state_names: names(&["theta", "thetadot", "motor_heat"]),
            action_names: names(&["torque"]),
            adversary_names: names(&["torque"]),
        }
    }

    /// Moment of inertia of everything that turns, about the axis (kg·m²): the rod about its
    /// end (parallel-axis theorem), the clog at the rod's end, both rotors through the gear.
    pub fn axis_inertia(&self) -> f64 {
        let half = self.rod_length / 2.0;
        self.rod_inertia
            + self.rod_mass * half * half
            + self.end_mass * self.rod_length * self.rod_length
            + 2.0 * self.gear_ratio * self.gear_ratio * self.rotor_inertia
    }

    /// The largest gravity torque (rod horizontal), N·m: `g·(m·L/2 + m_c·L)`.
    pub fn gravity_torque(&self) -> f64 {
        self.g * (self.rod_mass * self.rod_length / 2.0 + self.end_mass * self.rod_length)
    }

    /// Torque at the axis per ampere of one motor (N·m/A): `k_t·N`.
    pub fn torque_per_amp(&self) -> f64 {
        self.torque_constant * self.gear_ratio
    }

    /// One motor's torque at its largest current (N·m).
    pub fn max_motor_torque(&self) -> f64 {
        self.torque_per_amp() * self.max_action * self.ma_per_unit / 1000.0
    }

    /// Viscous friction of the axis: both motors (N·m·s/rad).
    pub fn total_damping(&self) -> f64 {
        2.0 * self.motor_damping
    }

    /// Coulomb friction of the axis: both motors (N·m).
    pub fn total_friction(&self) -> f64 {
        2.0 * self.motor_friction
    }

    /// One encoder count (rad).
    pub fn count_angle(&self) -> f64 {
        2.0 * PI / self.encoder_counts as f64
    }
}

/// The motors' thermal state, for whoever drives a real rig or a twin.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ThermalStatus {
    /// The used fraction of each motor's budget: [protagonist, adversary].
    pub heat: [f64; 2],
    /// The cool-down the last reset called for (s): 0 unless a motor's budget was spent. A rig
    /// driver must let the motors rest this long before driving the episode.
    pub pause_s: f64,
    /// Cool-down pauses since the environment was built.
    pub pauses: u64,
    /// Seconds of motor use since the environment was built (steps × dt).
    pub motor_seconds: f64,
}

impl ThermalStatus {
    /// The one line a rig driver prints when the last reset called for a cool-down, else None.
    pub fn message(&self, cfg: &RigConfig) -> Option<String> {
        (self.pause_s > 0.0).then(|| {
            format!(
                "rig-v0: a motor's thermal budget is spent ({:.0} min of use at {:.0} mA RMS, cool-down {} of this rig): let the motors rest {:.0} s before driving the next episode",
                cfg.thermal_limit_s / 60.0,
                cfg.thermal_current_ma,
                self.pauses,
                self.pause_s
            )
        })
    }
}

/// The rig model.
pub struct Rig {
    cfg: RigConfig,
    spec: EnvSpec,
    theta: f64,
    thetadot: f64,
    /// Encoder count of the last reading, and the one before (velocity = their difference).
    count: i64,
    /// Unclipped velocity estimate of the last reading (the soft limit reads it).
    v_raw: f64,
    obs: [f64; 3],
    /// Commands waiting to flow, oldest first: (protagonist mA, adversary mA).
    pending: [(f64, f64); MAX_LATENCY],
    steps: usize,
    started: bool,
    done: bool,
    rng: ChaCha8Rng,
    applied_p: [f64; 1],
    applied_a: [f64; 1],
    /// Impact torque asked of the adversary motor (N·m) on the following steps.
    external_torque: f64,
    thermal: ThermalStatus,
    // Derived constants.
    inertia: f64,
    gravity: f64,
    torque_per_ma: f64,
    damping: f64,
    friction: f64,
    max_ma: f64,
}

impl Rig {
    pub fn new(cfg: RigConfig) -> Result<Self, EnvError> {
        cfg.validate()?;
        Ok(Rig {
            spec: cfg.spec(),
            theta: PI,
            thetadot: 0.0,
            count: 0,
            v_raw: 0.0,
            obs: [0.0; 3],
            pending: [(0.0, 0.0); MAX_LATENCY],
            steps: 0,
            started: false,
            done: false,
            rng: ChaCha8Rng::seed_from_u64(0),
            applied_p: [0.0],
            applied_a: [0.0],
            external_torque: 0.0,
            thermal: ThermalStatus::default(),
            inertia: cfg.axis_inertia(),
            gravity: cfg.gravity_torque(),
            torque_per_ma: cfg.torque_per_amp() / 1000.0,
            damping: cfg.total_damping(),
            friction: cfg.total_friction(),
            max_ma: cfg.max_action * cfg.ma_per_unit,
            cfg,
        })
    }

    pub fn config(&self) -> &RigConfig {
        &self.cfg
    }

    /// The motors' thermal state (see the module documentation).
    pub fn thermal(&self) -> ThermalStatus {
        self.thermal
    }

    /// The currents (mA) flowing during the last step: [protagonist, adversary motor], the
    /// impact included in the adversary's.
    pub fn currents_ma(&self) -> [f64; 2] {
        [
            self.applied_p[0] * self.cfg.ma_per_unit,
            self.applied_a[0] * self.cfg.ma_per_unit,
        ]
    }

    /// The angle the encoder reads now (rad, a whole number of counts).
    pub fn measured_theta(&self) -> f64 {
        self.count as f64 * self.cfg.count_angle()
    }

    /// Mechanical energy about the upright position (J): ½Iθ̇² + G·cos θ.
    pub fn energy(&self) -> f64 {
        0.5 * self.inertia * self.thetadot * self.thetadot + self.gravity * self.theta.cos()
    }

    fn read_encoder(&mut self) -> i64 {
        (self.theta / self.cfg.count_angle()).round() as i64
    }

    /// The observation of the measurement just taken.
    fn observe(&mut self) {
        let th = self.measured_theta();
        let v = self.v_raw.clamp(-self.cfg.max_speed, self.cfg.max_speed);
        let (s, c) = th.sin_cos();
        self.obs = [c, s, v];
    }

    fn start_episode(&mut self) -> &[f64] {
        self.steps = 0;
        self.started = true;
        self.done = false;
        self.external_torque = 0.0;
        self.pending = [(0.0, 0.0); MAX_LATENCY];
        self.count = self.read_encoder();
        // The controller's reset waits until the rod is at rest and reports velocity 0.
        self.v_raw = 0.0;
        self.observe();
        &self.obs
    }

    /// The cool-down check at the start of an episode.
    fn cool_down_if_spent(&mut self) {
        self.thermal.pause_s = 0.0;
        if self.cfg.thermal_limit_s > 0.0 && self.thermal.heat.iter().any(|&h| h >= 1.0) {
            self.thermal.pause_s = self.cfg.cooldown_s;
            self.thermal.pauses += 1;
            self.thermal.heat = [0.0, 0.0];
        }
    }

    /// A command (action units) after the speed soft-limit, clipped, in mA.
    fn command_ma(&self, action: f64, bound: f64) -> f64 {
        let v = self.v_raw;
        let limited = if v.abs() > self.cfg.max_speed {
            match self.cfg.soft_limit {
                SoftLimit::Scale => action * self.cfg.max_speed / v.abs(),
                SoftLimit::Original => action * self.cfg.max_speed / v,
            }
        } else {
            action
        };
        limited.clamp(-bound, bound) * self.cfg.ma_per_unit
    }

    /// Advances the true state by `dt` under a constant motor torque `tau` (N·m): semi-implicit
    /// Euler substeps; Coulomb friction holds the rod when the other torques cannot overcome it
    /// and stops it (instead of reversing it) within a substep.
    fn integrate(&mut self, tau: f64) {
        let h = self.cfg.dt / self.cfg.substeps as f64;
        let (inertia, grav, b, c) = (self.inertia, self.gravity, self.damping, self.friction);
        let (mut th, mut w) = (self.theta, self.thetadot);
        for _ in 0..self.cfg.substeps {
            let drive = tau + grav * th.sin() - b * w;
            if w == 0.0 {
                if drive.abs() <= c {
                    // Static friction holds.
                    continue;
                }
                w = (drive - c * drive.signum()) / inertia * h;
            } else {
                let next = w + (drive - c * w.signum()) / inertia * h;
                // Friction alone cannot reverse the motion: stop at zero instead.
                w = if next.signum() != w.signum() && drive.abs() <= c {
                    0.0
                } else {
                    next
                };
            }
            th += w * h;
        }
        self.theta = th;
        self.thetadot = w;
    }
}

impl Env for Rig {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&[f64], EnvError> {
        if let Some(seed) = seed {
            self.rng = ChaCha8Rng::seed_from_u64(seed);
        }
        let [tl, th] = self.cfg.init_theta;
        let [dl, dh] = self.cfg.init_thetadot;
        let u1: f64 = self.rng.random();
        let u2: f64 = self.rng.random();
        self.theta = tl + (th - tl) * u1;
        self.thetadot = dl + (dh - dl) * u2;
        self.cool_down_if_spent();
        Ok(self.start_episode())
    }

    fn step(&mut self, protagonist: &[f64], adversary: &[f64]) -> Result<Step<'_>, EnvError> {
        check_step(&self.spec, protagonist, adversary, self.started, self.done)?;
        let bound = self.cfg.max_action;
        let a_p = protagonist[0].clamp(-bound, bound);
        let adv_bound = self.spec.adversary_bound.min(bound);
        let a_a = adversary
            .first()
            .map_or(0.0, |a| a.clamp(-adv_bound, adv_bound));

        // 1. The cost of the state measured at the start of the step and of the request.
        let th_m = angle_normalize(self.measured_theta());
        let v_m = self.obs[2];
        let cost =
            th_m * th_m + self.cfg.velocity_cost * v_m * v_m + self.cfg.action_cost * a_p * a_p;

        // 2. Soft limit and clip, in mA; 3. latency.
        let command = (self.command_ma(a_p, bound), self.command_ma(a_a, adv_bound));
        let lat = self.cfg.latency_steps;
        let (i_p, i_a) = if lat == 0 {
            command
        } else {
            let flowing = self.pending[0];
            self.pending.copy_within(1..lat, 0);
            self.pending[lat - 1] = command;
            flowing
        };
        // An impact is delivered by the adversary motor: its current, within the motor's limit.
        let i_a = if self.external_torque != 0.0 {
            (i_a + self.external_torque / self.torque_per_ma).clamp(-self.max_ma, self.max_ma)
        } else {
            i_a
        };

        // 4. Move.
        self.integrate(self.torque_per_ma * (i_p + i_a));

        // 5. Read the encoder.
        let count = self.read_encoder();
        self.v_raw = (count - self.count) as f64 * self.cfg.count_angle() / self.cfg.dt;
        self.count = count;
        self.observe();

        // Heat.
        if self.cfg.thermal_limit_s > 0.0 {
            let per = self.cfg.dt / self.cfg.thermal_limit_s;
            let i_ref = self.cfg.thermal_current_ma;
            self.thermal.heat[0] += (i_p / i_ref).powi(2) * per;
            self.thermal.heat[1] += (i_a / i_ref).powi(2) * per;
        }
        self.thermal.motor_seconds += self.cfg.dt;

        self.applied_p = [i_p / self.cfg.ma_per_unit];
        self.applied_a = [i_a / self.cfg.ma_per_unit];
        self.steps += 1;
        let truncated = self.steps >= self.cfg.time_limit;
        self.done = truncated;
        Ok(Step {
            obs: &self.obs,
            reward: -cost,
            terminated: false,
            truncated,
            applied_protagonist: &self.applied_p,
            applied_adversary: &self.applied_a,
        })
    }

    fn state(&self) -> Vec<f64> {
        let heat = self.thermal.heat[0].max(self.thermal.heat[1]);
        vec![self.theta, self.thetadot, heat]
    }

    /// `[θ, θ̇]` (or `[θ, θ̇, motor_heat]`, which sets both motors' heat).
    fn set_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        let ok = state.iter().all(|v| v.is_finite());
        match state {
            [th, thdot] if ok => {
                self.theta = *th;
                self.thetadot = *thdot;
            }
            [th, thdot, heat] if ok && *heat >= 0.0 => {
                self.theta = *th;
                self.thetadot = *thdot;
                self.thermal.heat = [*heat, *heat];
            }
            _ => {
                return Err(EnvError::InvalidState(format!(
                    "the rig's state is [theta, thetadot] or [theta, thetadot, motor_heat] (finite numbers, heat >= 0), got {state:?}"
                )))
            }
        }
        Ok(self.start_episode())
    }

    /// `[encoder angle, velocity estimate (unclipped), motor_heat]`: what the rig's controller
    /// measures, and what the twin publishes as the joint state.
    fn measured_state(&self) -> Vec<f64> {
        let heat = self.thermal.heat[0].max(self.thermal.heat[1]);
        vec![self.measured_theta(), self.v_raw, heat]
    }

    /// As `set_state`, but the velocity given is the velocity estimate too (a measurement
    /// mid-motion, not a rod at rest after a reset), so the observation carries it.
    fn set_measured_state(&mut self, state: &[f64]) -> Result<&[f64], EnvError> {
        self.set_state(state)?;
        self.v_raw = self.thetadot;
        self.observe();
        Ok(&self.obs)
    }

    fn set_difficulty(&mut self, difficulty: f64) -> Result<(), EnvError> {
        check_difficulty(difficulty)?;
        self.spec.adversary_bound = difficulty * self.cfg.max_action;
        Ok(())
    }

    /// An impact torque (N·m) that the adversary motor delivers on the following steps, added to
    /// its current and limited by it (at most `max_motor_torque`, 0.18 N·m by default).
    fn set_external_force(&mut self, force: &[f64]) -> Result<(), EnvError> {
        check_action("external force", force, 1)?;
        self.external_torque = force[0];
        Ok(())
    }
}

fn spec(p: &EnvParams) -> Result<EnvSpec, EnvError> {
    Ok(RigConfig::from_params(p)?.spec())
}

fn make(p: &EnvParams) -> Result<Box<dyn Env>, EnvError> {
    Ok(Box::new(Rig::new(RigConfig::from_params(p)?)?))
}

/// `rig-v0` in the registry.
pub const ENTRY: EnvEntry = EnvEntry {
    name: NAME,
    description: "one pendulum of the paper's dual-pendulum rig: 30 Hz, latency, encoder, two motors' friction, speed soft-limit, thermal budget (docs/rig.md)",
    parameters: RigConfig::fields,
    spec,
    make,
    // Every value is recorded, so the record does not depend on the file staying where it was.
    resolve: |p| {
        RigConfig::from_params(p).map(|c| {
            EnvParams::of(&RigConfig {
                params_file: String::new(),
                ..c
            })
        })
    },
    card: None,
    learning: None,
};
