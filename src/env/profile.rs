//! A task's robustness profile: what the card shifts and how hard it pushes, in the task's own
//! parameters and units. The card (`experiments::robustness`) builds its battery from this, so
//! any task with a profile has a card; the disturbances that need no knowledge of the task
//! (random and inverse opponents, observation noise, delays, actuator gain) are the same for
//! every task.

/// How the card moves one parameter.
#[derive(Clone, Debug, PartialEq)]
pub enum Levels {
    /// Multiples of the nominal value, 2^(k/3) for k = −3 … 3 without 0 (half to twice); the
    /// joint grid draws it log-uniformly in the same range.
    Scale,
    /// These values (the nominal is 0), shown with `decimals` decimals; the joint grid draws
    /// it uniformly from 0 to the largest.
    Values { values: Vec<f64>, decimals: usize },
}

/// One parameter the card shifts: a panel of its figure.
#[derive(Clone, Debug, PartialEq)]
pub struct Shift {
    /// The test's name (`mass`).
    pub group: &'static str,
    /// The task's parameter (`m`).
    pub parameter: &'static str,
    /// Its symbol in the joint grid's labels (`m`).
    pub symbol: &'static str,
    /// The panel's axis (`m / nominal`, `damping (N m s/rad)`).
    pub axis: &'static str,
    pub levels: Levels,
}

/// Impulses: an external force of 2 and 4 × `unit` along `direction` (sign drawn per episode).
#[derive(Clone, Debug, PartialEq)]
pub struct ImpulseProfile {
    /// The actuator limit in the external force's units (N·m on the pendulum).
    pub unit: f64,
    /// The force's direction, one value per dimension of [`super::Env::set_external_force`].
    pub direction: Vec<f64>,
    /// The panel's axis (`torque (N m)`).
    pub axis: &'static str,
    /// The unit shown with a level (`N m`).
    pub unit_label: &'static str,
}

/// What the card needs of a task, from its nominal parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct CardProfile {
    /// The parameter shifts in figure order; the joint grid moves all of them at once, drawn
    /// in this order.
    pub shifts: Vec<Shift>,
    /// Impulses, where the task takes an external force.
    pub impulse: Option<ImpulseProfile>,
}
