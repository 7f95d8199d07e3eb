//! Command-line flags derived from the library's field tables ([`ara3c::fields::Field`]).
//!
//! Why by hand and not `#[derive(Args)]`: the fields are declared once, in the library, beside
//! the struct they fill (the training config, each environment's parameters, the perturbation
//! wrappers); a derived flag struct would be a second copy to keep in step. clap's builder API
//! takes the table as it is. The flags given become a TOML table that the library merges over
//! the config file, so serde decides what is valid, and says so, in one place.

use ara3c::fields::{Field, Kind};
use clap::{Arg, ArgAction, ArgMatches, Command};

/// Fields that fill one table: the top level (`table = None`) or a sub-table such as `physics`.
pub struct Group {
    pub table: Option<&'static str>,
    pub heading: &'static str,
    pub fields: Vec<Field>,
}

fn value_name(kind: Kind) -> &'static str {
    match kind {
        Kind::Float => "X",
        Kind::Int => "N",
        Kind::Bool => "BOOL",
        Kind::Text => "NAME",
        Kind::Dir => "DIR",
        Kind::Range => "LOW,HIGH",
        Kind::IntList => "N,N,..",
        Kind::Parsed => "VALUE",
    }
}

/// The id of a field's argument: unique across groups.
fn id(group: &Group, field: &Field) -> String {
    format!("{}.{}", group.table.unwrap_or("config"), field.name)
}

/// Adds one flag per field (a name already taken by an earlier group is skipped).
pub fn add_flags(mut cmd: Command, groups: &[Group]) -> Command {
    let mut taken: Vec<String> = cmd
        .get_arguments()
        .filter_map(|a| a.get_long().map(str::to_string))
        .collect();
    for g in groups {
        for f in &g.fields {
            let long = f.flag();
            if taken.contains(&long) {
                continue;
            }
            taken.push(long.clone());
            // A text field whose default is empty (e.g. `--tensorboard`) is off unless given.
            let help = if f.kind == Kind::Bool && f.default == "true" {
                format!("{} [default: on; --{}=false turns it off]", f.help, long)
            } else if f.kind == Kind::Bool {
                format!("{} [default: off]", f.help)
            } else if f.default.is_empty() {
                format!("{} [default: none]", f.help)
            } else {
                format!("{} [default: {}]", f.help, f.default)
            };
            let arg = Arg::new(id(g, f))
                .long(long)
                .help(help)
                .help_heading(g.heading)
                .required(false);
            let arg = match f.kind {
                // `--flag` sets it; `--flag=false` clears a field that is on by default.
                Kind::Bool => arg
                    .action(ArgAction::Set)
                    .num_args(0..=1)
                    .require_equals(true)
                    .default_missing_value("true")
                    .value_parser(clap::value_parser!(bool))
                    .hide_possible_values(true)
                    .value_name("BOOL"),
                kind => arg
                    .action(ArgAction::Set)
                    .value_name(value_name(kind))
                    .allow_hyphen_values(true),
            };
            cmd = cmd.arg(arg);
        }
    }
    cmd
}

/// The flags given, as a TOML table shaped like the config (sub-tables for grouped fields).
pub fn collect(m: &ArgMatches, groups: &[Group]) -> Result<toml::Table, clap::Error> {
    let mut out = toml::Table::new();
    for g in groups {
        for f in &g.fields {
            let id = id(g, f);
            // A field skipped by `add_flags` (its name was taken) has no argument here.
            let Ok(present) = m.try_contains_id(&id) else {
                continue;
            };
            let text = match f.kind {
                Kind::Bool => match m.try_get_one::<bool>(&id) {
                    Ok(Some(b)) => b.to_string(),
                    _ => continue,
                },
                _ if !present => continue,
                _ => match m.try_get_one::<String>(&id) {
                    Ok(Some(t)) => t.clone(),
                    _ => continue,
                },
            };
            let value = f.to_value(&text).map_err(|why| {
                clap::Error::raw(clap::error::ErrorKind::InvalidValue, why.to_string())
            })?;
            let table = match g.table {
                None => &mut out,
                Some(t) => out
                    .entry(t)
                    .or_insert_with(|| toml::Value::Table(Default::default()))
                    .as_table_mut()
                    .expect("a group's entry is a table"),
            };
            table.insert(f.name.to_string(), value);
        }
    }
    Ok(out)
}

/// The check of a flag table that needs none.
pub fn no_check(_: &toml::Table) -> Result<(), String> {
    Ok(())
}

/// Declares a clap `Args` type whose flags are the fields of `$groups` (an expression giving a
/// `Vec<Group>`), collected into a TOML table of overrides. With `check = f`, `f(&table)`
/// (returning `Result<(), String>`) vets the values while the command line is parsed, for
/// tables whose struct is known without context (the perturbations), so a bad value is a usage
/// error before any work starts.
#[allow(unused_macros)]
macro_rules! field_flags {
    ($(#[$meta:meta])* $name:ident, $groups:expr, check = $check:path) => {
        $(#[$meta])*
        #[derive(Clone, Debug, Default)]
        pub struct $name(pub toml::Table);

        impl clap::FromArgMatches for $name {
            fn from_arg_matches(m: &clap::ArgMatches) -> Result<Self, clap::Error> {
                let table = $crate::cli::fields::collect(m, &$groups)?;
                $check(&table).map_err(|why| {
                    clap::Error::raw(clap::error::ErrorKind::InvalidValue, why.to_string())
                })?;
                Ok($name(table))
            }
            fn update_from_arg_matches(&mut self, m: &clap::ArgMatches) -> Result<(), clap::Error> {
                *self = Self::from_arg_matches(m)?;
                Ok(())
            }
        }

        impl clap::Args for $name {
            fn augment_args(cmd: clap::Command) -> clap::Command {
                $crate::cli::fields::add_flags(cmd, &$groups)
            }
            fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
                Self::augment_args(cmd)
            }
        }
    };
    ($(#[$meta:meta])* $name:ident, $groups:expr) => {
        $crate::cli::fields::field_flags!($(#[$meta])* $name, $groups, check = $crate::cli::fields::no_check);
    };
}
#[allow(unused_imports)]
pub(crate) use field_flags;
