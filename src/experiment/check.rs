//! Checking a config's values: [`Check`], whose errors name the file and the dotted field,
//! and [`parse_toml`], whose errors name the field path and line.

use serde::de::DeserializeOwned;

use crate::error::{Error, Result};

/// Deserialise TOML text into `T`, with one-line errors naming the field path.
pub fn parse_toml<T: DeserializeOwned>(text: &str, file: &str) -> Result<T> {
    let line_of = |span: Option<std::ops::Range<usize>>| {
        span.map(|s| {
            format!(
                " (line {})",
                text[..s.start.min(text.len())].lines().count().max(1)
            )
        })
        .unwrap_or_default()
    };
    let de = toml::Deserializer::parse(text).map_err(|e| {
        Error::config(
            file,
            "<toml>",
            format!("{}{}", one_line(e.message()), line_of(e.span())),
        )
    })?;
    serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let inner = e.into_inner();
        Error::config(
            file,
            if field == "." {
                "<root>".to_string()
            } else {
                field
            },
            format!("{}{}", one_line(inner.message()), line_of(inner.span())),
        )
    })
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The most episodes or environment steps one unit (one agent × one seed) may run: 10^10,
/// three orders of magnitude above the thesis' longest unit (RoboSumo's 600 M steps), so a
/// typing mistake (`epochs = 1000000000000`) is refused instead of starting a run that never
/// ends.
pub const MAX_UNIT_LENGTH: u64 = 10_000_000_000;

/// Range checks that produce config errors naming the field.
#[derive(Debug, Clone, Copy)]
pub struct Check<'a> {
    /// The config file named in errors.
    pub file: &'a str,
}

impl Check<'_> {
    /// Fail with `message` for `field` unless `ok`.
    pub fn ensure(&self, ok: bool, field: &str, message: &str) -> Result<()> {
        if ok {
            Ok(())
        } else {
            Err(Error::config(self.file, field, message))
        }
    }

    /// `value` must be finite and > 0.
    pub fn positive(&self, field: &str, value: f64) -> Result<()> {
        self.ensure(
            value.is_finite() && value > 0.0,
            field,
            &format!("must be a finite number > 0, got {value}"),
        )
    }

    /// `value` must lie in `[lo, hi]`.
    pub fn in_range(&self, field: &str, value: f64, lo: f64, hi: f64) -> Result<()> {
        self.ensure(
            value.is_finite() && (lo..=hi).contains(&value),
            field,
            &format!("must be in [{lo}, {hi}], got {value}"),
        )
    }

    /// The agents of section `section` (e.g. `gridworld`): at least one, each named with
    /// letters, digits, '_' or '-' (the name is a directory), no name twice.
    pub fn agent_names<'n>(
        &self,
        section: &str,
        names: impl IntoIterator<Item = &'n str>,
    ) -> Result<()> {
        let names: Vec<&str> = names.into_iter().collect();
        self.ensure(
            !names.is_empty(),
            &format!("{section}.agents"),
            "must list at least one agent",
        )?;
        for (i, name) in names.iter().enumerate() {
            let field = format!("{section}.agents[{i}].name");
            self.ensure(
                !name.is_empty()
                    && name
                        .chars()
                        .all(|ch| ch.is_ascii_alphanumeric() || "_-".contains(ch)),
                &field,
                "must be a non-empty name of letters, digits, '_' or '-'",
            )?;
            self.ensure(
                names.iter().filter(|n| *n == name).count() == 1,
                &field,
                &format!("agent name '{name}' is used twice"),
            )?;
        }
        Ok(())
    }

    /// `id` must be a continuous-control env of the registry ([`crate::env::continuous::ids`]).
    pub fn continuous_env(&self, field: &str, id: &str) -> Result<()> {
        crate::env::continuous::check_id(id).map_err(|m| Error::config(self.file, field, m))
    }

    /// A count must be at least `min`.
    pub fn at_least(&self, field: &str, value: u64, min: u64) -> Result<()> {
        self.ensure(
            value >= min,
            field,
            &format!("must be at least {min}, got {value}"),
        )
    }

    /// A count must be at most `max` (`why` says what the bound comes from).
    pub fn at_most(&self, field: &str, value: u64, max: u64, why: &str) -> Result<()> {
        self.ensure(
            value <= max,
            field,
            &format!("must be at most {max} ({why}), got {value}"),
        )
    }

    /// The product of `factors` (a total of episodes or steps), refused for `field` if it
    /// does not fit in 64 bits.
    pub fn product(&self, field: &str, factors: &[u64]) -> Result<u64> {
        let total = factors
            .iter()
            .try_fold(1u64, |acc, &f| acc.checked_mul(f))
            .ok_or_else(|| {
                Error::config(
                    self.file,
                    field,
                    format!(
                        "the total it makes ({}) does not fit in 64 bits",
                        factors
                            .iter()
                            .map(u64::to_string)
                            .collect::<Vec<_>>()
                            .join(" × ")
                    ),
                )
            })?;
        self.ensure(
            total <= MAX_UNIT_LENGTH,
            field,
            &format!(
                "the total it makes ({total}) exceeds {MAX_UNIT_LENGTH}, the most one unit may run"
            ),
        )?;
        Ok(total)
    }

    /// An estimate of the memory one unit needs for `what` (driven by `field`), refused before
    /// anything is allocated or written if it exceeds the memory this machine has available
    /// (`MemAvailable` of /proc/meminfo; no check where that cannot be read).
    pub fn fits(&self, field: &str, bytes: f64, what: &str) -> Result<()> {
        let Some(avail) = available_memory() else {
            return Ok(());
        };
        self.ensure(
            bytes <= avail as f64,
            field,
            &format!(
                "needs about {} for {what}, more than the {} this machine has available",
                gigabytes(bytes),
                gigabytes(avail as f64)
            ),
        )
    }
}

/// `bytes` as GB with one decimal (`0.4 GB`; `400000.0 GB`).
fn gigabytes(bytes: f64) -> String {
    format!("{:.1} GB", bytes / 1e9)
}

/// The memory available to a new process, in bytes (Linux `MemAvailable`).
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kb.checked_mul(1024)
}
