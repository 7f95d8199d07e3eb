//! Gymnasium's MuJoCo tasks (v5), natively, as two-player games: the protagonist drives the
//! motors, the adversary pushes named bodies (`xfrc_applied`, as in RARL, Pinto et al. 2017).
//!
//! Each task is Gymnasium 1.4.0's definition step for step (`gymnasium/envs/mujoco/*_v5.py`):
//! the same model file (the wheel's own, fetched at build time), `ctrl = action` unclipped (MuJoCo's
//! ctrlrange clamps), `mj_step` × frame skip then `mj_rnePostConstraint`, the same observation,
//! reward terms, termination and 1000-step truncation; only the reset noise draws are ours.
//! `tests/mujoco.rs` replays trajectories recorded from Gymnasium itself and checks every
//! observation and reward to 1e-9.
//!
//! A task is one [`Task`] table below plus its line in the registry: the physics parameters
//! (body masses, floor friction, damping, gear, gravity) and the adversary's bodies are data.

pub mod ffi;
pub mod replay;
mod task;

pub use ffi::{version, MUJOCO_VERSION};
pub use task::{physics_rate, Mujoco, Task};

use super::{EnvEntry, LearningDefaults};

/// What a task's step computes, after Gymnasium's `*_v5.py`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    /// `InvertedPendulum-v5`: reward 1 while |pole angle| ≤ 0.2; obs `qpos, qvel`.
    InvertedPendulum,
    /// `HalfCheetah-v5`: ẋ − 0.1‖a‖²; obs `qpos[1:], qvel`; never terminates.
    HalfCheetah,
    /// `Hopper-v5`: ẋ + healthy − 1e-3‖a‖²; obs `qpos[1:], clip(qvel, ±10)`.
    Hopper,
    /// `Walker2d-v5`: as Hopper with its own healthy ranges.
    Walker2d,
    /// `Ant-v5`: ẋ (torso) + healthy − 0.5‖a‖² − 5e-4‖clip(cfrc_ext, ±1)‖²; obs `qpos[2:],
    /// qvel, clip(cfrc_ext[1:], ±1)`.
    Ant,
}

/// The body a parameter or a push refers to: its name in the model, or (Ant's unnamed feet)
/// its index.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Body {
    Named(&'static str),
    Index(usize),
}

/// A body whose mass is a parameter: `<param>` (kg) with the model's value as default.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MassParam {
    pub param: &'static str,
    pub body: Body,
    pub nominal: f64,
}

/// A body the adversary pushes, with a 2-D force along world axes `axes` (0 = x, 1 = y, 2 = z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Push {
    pub label: &'static str,
    pub body: Body,
    pub axes: [usize; 2],
}

const PLANAR: [usize; 2] = [0, 2];

pub const INVERTED_PENDULUM: Task = Task {
    name: "InvertedPendulum-v5",
    description: "Gymnasium's InvertedPendulum-v5 (MuJoCo): balance a pole on a cart; the adversary pushes the pole (x, z)",
    xml: "inverted_pendulum.xml",
    frame_skip: 2,
    kind: Kind::InvertedPendulum,
    reset_noise: 0.01,
    masses: &[
        MassParam { param: "cart_mass", body: Body::Named("cart"), nominal: 10.47197551196598 },
        MassParam { param: "pole_mass", body: Body::Named("pole"), nominal: 5.018591641363306 },
    ],
    friction: None,
    pushes: &[Push { label: "pole", body: Body::Named("pole"), axes: PLANAR }],
    // RRLS (rrls/envs/inverted_pendulum.py): pole mass [1, 31], cart mass [1, 11].
    learning: learning([500.0, 900.0]),
    uncertainty: &[("pole_mass", 1.0, 31.0), ("cart_mass", 1.0, 11.0)],
};

pub const HALF_CHEETAH: Task = Task {
    name: "HalfCheetah-v5",
    description: "Gymnasium's HalfCheetah-v5 (MuJoCo): run forward; the adversary pushes the torso and both feet (x, z)",
    xml: "half_cheetah.xml",
    frame_skip: 5,
    kind: Kind::HalfCheetah,
    reset_noise: 0.1,
    masses: &[
        MassParam { param: "torso_mass", body: Body::Named("torso"), nominal: 6.25020920502092 },
        MassParam { param: "bthigh_mass", body: Body::Named("bthigh"), nominal: 1.5435146443514645 },
        MassParam { param: "fthigh_mass", body: Body::Named("fthigh"), nominal: 1.4380753138075317 },
    ],
    friction: Some(0.4),
    pushes: &[
        Push { label: "torso", body: Body::Named("torso"), axes: PLANAR },
        Push { label: "bfoot", body: Body::Named("bfoot"), axes: PLANAR },
        Push { label: "ffoot", body: Body::Named("ffoot"), axes: PLANAR },
    ],
    // RRLS (rrls/envs/half_cheetah.py): friction [0.1, 4], torso [0.1, 7], back thigh [0.1, 3].
    learning: learning([1000.0, 3000.0]),
    uncertainty: &[("floor_friction", 0.1, 4.0), ("torso_mass", 0.1, 7.0), ("bthigh_mass", 0.1, 3.0)],
};

pub const HOPPER: Task = Task {
    name: "Hopper-v5",
    description: "Gymnasium's Hopper-v5 (MuJoCo): hop forward without falling; the adversary pushes the foot (x, z)",
    xml: "hopper.xml",
    frame_skip: 4,
    kind: Kind::Hopper,
    reset_noise: 5e-3,
    masses: &[
        MassParam { param: "torso_mass", body: Body::Named("torso"), nominal: 3.6651914291880923 },
        MassParam { param: "thigh_mass", body: Body::Named("thigh"), nominal: 4.057890510886818 },
        MassParam { param: "leg_mass", body: Body::Named("leg"), nominal: 2.7813566959781637 },
        MassParam { param: "foot_mass", body: Body::Named("foot"), nominal: 5.315574769873931 },
    ],
    friction: Some(1.0),
    pushes: &[Push { label: "foot", body: Body::Named("foot"), axes: PLANAR }],
    // RRLS (rrls/envs/hopper.py): friction [0.1, 3], torso [0.1, 3], thigh [0.1, 4].
    learning: learning([1000.0, 2500.0]),
    uncertainty: &[("floor_friction", 0.1, 3.0), ("torso_mass", 0.1, 3.0), ("thigh_mass", 0.1, 4.0)],
};

pub const WALKER2D: Task = Task {
    name: "Walker2d-v5",
    description: "Gymnasium's Walker2d-v5 (MuJoCo): walk forward without falling; the adversary pushes both feet (x, z)",
    xml: "walker2d_v5.xml",
    frame_skip: 4,
    kind: Kind::Walker2d,
    reset_noise: 5e-3,
    masses: &[
        MassParam { param: "torso_mass", body: Body::Named("torso"), nominal: 3.6651914291880923 },
        MassParam { param: "thigh_mass", body: Body::Named("thigh"), nominal: 4.057890510886818 },
        MassParam { param: "thigh_left_mass", body: Body::Named("thigh_left"), nominal: 4.057890510886818 },
    ],
    friction: Some(0.7),
    pushes: &[
        Push { label: "foot", body: Body::Named("foot"), axes: PLANAR },
        Push { label: "foot_left", body: Body::Named("foot_left"), axes: PLANAR },
    ],
    // RRLS (rrls/envs/walker.py): friction [0.1, 4], torso [0.1, 5], thigh [0.1, 6].
    learning: learning([1000.0, 2500.0]),
    uncertainty: &[("floor_friction", 0.1, 4.0), ("torso_mass", 0.1, 5.0), ("thigh_mass", 0.1, 6.0)],
};

pub const ANT: Task = Task {
    name: "Ant-v5",
    description: "Gymnasium's Ant-v5 (MuJoCo): walk forward on four legs; the adversary pushes the four feet (x, y)",
    xml: "ant.xml",
    frame_skip: 5,
    kind: Kind::Ant,
    reset_noise: 0.1,
    masses: &[
        MassParam { param: "torso_mass", body: Body::Named("torso"), nominal: 0.32724923474893675 },
        MassParam { param: "front_left_leg_mass", body: Body::Named("front_left_leg"), nominal: 0.03915775372846671 },
        MassParam { param: "front_right_leg_mass", body: Body::Named("front_right_leg"), nominal: 0.03915775372846671 },
    ],
    friction: Some(1.0),
    // The feet are the unnamed bodies after each leg's `aux_*` body in Gymnasium's ant.xml.
    pushes: &[
        Push { label: "front_left_foot", body: Body::Index(4), axes: [0, 1] },
        Push { label: "front_right_foot", body: Body::Index(7), axes: [0, 1] },
        Push { label: "back_foot", body: Body::Index(10), axes: [0, 1] },
        Push { label: "right_back_foot", body: Body::Index(13), axes: [0, 1] },
    ],
    // RRLS (rrls/envs/ant.py): torso [0.1, 3], front-left and front-right leg [0.01, 3].
    learning: learning([1000.0, 2500.0]),
    uncertainty: &[
        ("torso_mass", 0.1, 3.0),
        ("front_left_leg_mass", 0.01, 3.0),
        ("front_right_leg_mass", 0.01, 3.0),
    ],
};

/// The learning defaults of the MuJoCo tasks: Gymnasium's rewards unscaled (they are O(1) per
/// step, as CleanRL's PPO sees them before its own return normalisation), and an adaptive band
/// at roughly a third to four fifths of a good policy's return. The bands are provisional: no
/// study has measured them yet (the robust MuJoCo benchmark will).
const fn learning(adaptive_band: [f64; 2]) -> LearningDefaults {
    LearningDefaults {
        reward_offset: 0.0,
        reward_scale: 1.0,
        adaptive_band,
    }
}

macro_rules! entry {
    ($task:expr) => {
        EnvEntry {
            name: $task.name,
            description: $task.description,
            parameters: || $task.fields(),
            spec: |p| $task.spec(p),
            make: |p| Ok(Box::new(Mujoco::new(&$task, p)?)),
            resolve: |p| $task.resolve(p),
            card: Some(|| $task.card()),
            learning: Some($task.learning),
        }
    };
}

pub const INVERTED_PENDULUM_ENTRY: EnvEntry = entry!(INVERTED_PENDULUM);
pub const HALF_CHEETAH_ENTRY: EnvEntry = entry!(HALF_CHEETAH);
pub const HOPPER_ENTRY: EnvEntry = entry!(HOPPER);
pub const WALKER2D_ENTRY: EnvEntry = entry!(WALKER2D);
pub const ANT_ENTRY: EnvEntry = entry!(ANT);

/// Every MuJoCo task, for `env replay` and the tests.
pub const TASKS: &[&Task] = &[&INVERTED_PENDULUM, &HALF_CHEETAH, &HOPPER, &WALKER2D, &ANT];

/// The task called `name`.
pub fn task(name: &str) -> Option<&'static Task> {
    TASKS.iter().copied().find(|t| t.name == name)
}
