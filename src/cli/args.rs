//! The training config's flags, derived from [`TrainConfig::fields`]: one flag per field,
//! collected into a TOML table of the fields given, which the train command merges over its base
//! config (defaults, `--config` file or the resumed run's). The physics flags are the
//! environment's own (`options::PhysicsArgs`).

use super::fields::{field_flags, Group};
use ara3c::config::TrainConfig;

field_flags!(
    /// Every field of the training config as a flag, e.g. `--actor-lr 3e-4`; only the flags
    /// given are in the table.
    TrainFlags,
    [Group {
        table: None,
        heading: "Training",
        fields: TrainConfig::fields(),
    }]
);
