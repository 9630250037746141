//! Experiment configs: TOML files deserialised with serde, unknown fields rejected, every
//! error reported on one line with the file, the dotted field path and what was expected.
//!
//! A config names the experiment, its seeds and scale, and holds exactly one experiment
//! section (`[gridworld]`, `[effective_lr]`, …); each section's defaults are the thesis'
//! settings, so a config only states what it changes.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::experiment::check::{Check, parse_toml};
use crate::experiment::for_each_kind;
use crate::experiment::kind::Experiment;
use crate::run::rundir::Identity;

/// Builds [`ExperimentConfig`] from the registry of kinds: the fields every file has, then
/// one optional field per kind's section, and the lookups over them.
macro_rules! experiment_config {
    ($( $(#[doc = $doc:literal])* $(#[cfg($cfg:meta)])? $key:ident : $ty:ty ),* $(,)?) => {
        /// A whole experiment file.
        #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields)]
        pub struct ExperimentConfig {
            /// Name of the experiment; its run directory is `<out>/<name>`.
            pub name: String,
            /// One run per seed (per agent); each seed derives every random stream of its run.
            #[serde(default = "default_seeds")]
            pub seeds: Vec<u64>,
            /// Fraction of the thesis' length to run (1 = full scale); each experiment says
            /// what it shortens. Figures made at a scale below 1 say so on the figure.
            #[serde(default = "one")]
            pub scale: f64,
            /// The run that forward transfer is measured against (e.g. the single-task run),
            /// by its name: a sibling run directory under the same `--out`. `cascade report
            /// --reference` overrides it; not part of any unit's identity (it changes no
            /// result).
            #[serde(default, skip_serializing_if = "Option::is_none")]
            pub reference: Option<String>,
            $(
                $(#[doc = $doc])*
                $(#[cfg($cfg)])?
                #[serde(default, skip_serializing_if = "Option::is_none")]
                pub $key: Option<$ty>,
            )*
        }

        impl ExperimentConfig {
            /// The section keys, in the registry's order.
            fn keys() -> Vec<&'static str> {
                [$( ($(cfg!($cfg) &&)? true, stringify!($key)) ),*]
                    .into_iter()
                    .filter_map(|(built, key)| built.then_some(key))
                    .collect()
            }

            /// Every experiment section present, with its key (a valid config has exactly
            /// one).
            fn sections(&self) -> Vec<(&'static str, &dyn Experiment)> {
                let mut found: Vec<(&'static str, &dyn Experiment)> = Vec::new();
                $(
                    $(#[cfg($cfg)])?
                    if let Some(x) = &self.$key {
                        found.push((stringify!($key), x));
                    }
                )*
                found
            }

            /// The experiment section, to change it.
            fn experiment_mut(&mut self) -> &mut dyn Experiment {
                $(
                    $(#[cfg($cfg)])?
                    if let Some(x) = &mut self.$key {
                        return x;
                    }
                )*
                unreachable!("validate() ensures exactly one section")
            }

            /// [`Experiment::complete_settings`] of the section in `top`.
            fn complete_settings(top: &mut serde_json::Map<String, serde_json::Value>) {
                $(
                    $(#[cfg($cfg)])?
                    if let Some(s) = top.get_mut(stringify!($key)).and_then(|v| v.as_object_mut()) {
                        <$ty as Experiment>::complete_settings(s);
                    }
                )*
            }
        }
    };
}

for_each_kind!(experiment_config);

fn default_seeds() -> Vec<u64> {
    vec![0, 1, 2]
}

fn one() -> f64 {
    1.0
}

impl ExperimentConfig {
    /// Read and validate a config file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Read the resolved config of a run directory (its `config.toml`).
    pub fn load_run(root: &Path) -> Result<Self> {
        let path = root.join(crate::run::rundir::CONFIG_FILE);
        if !path.exists() {
            return Err(Error::Invalid {
                path: root.to_owned(),
                message: format!(
                    "not a run directory (no {})",
                    crate::run::rundir::CONFIG_FILE
                ),
            });
        }
        Self::load(&path)
    }

    /// Parse and validate config text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self> {
        let mut cfg: Self = parse_toml(text, file)?;
        cfg.validate(file)?;
        cfg.experiment_mut().resolve_agents();
        Ok(cfg)
    }

    /// The experiment section.
    pub fn experiment(&self) -> &dyn Experiment {
        self.only_section().1
    }

    /// The experiment section's key (`"gridworld"`, `"deep_q"`, …).
    pub fn key(&self) -> &'static str {
        self.only_section().0
    }

    /// The one section of a validated config, with its key.
    fn only_section(&self) -> (&'static str, &dyn Experiment) {
        self.sections()
            .into_iter()
            .next()
            .expect("validate() ensures exactly one section")
    }

    /// The grid of units at the config's scale ([`Experiment::grid`]); `None` for an
    /// experiment without one (computed in the figure step).
    pub fn grid(&self) -> Option<crate::experiment::kind::Grid> {
        self.experiment().grid(self.scale)
    }

    /// The experiment section as its concrete type, if it is a `T`.
    pub fn section<T: Experiment>(&self) -> Option<&T> {
        (self.experiment().as_any() as &dyn std::any::Any).downcast_ref::<T>()
    }

    /// Check every value; the error names the first offending field.
    pub fn validate(&self, file: &str) -> Result<()> {
        let check = Check { file };
        check.ensure(!self.name.trim().is_empty(), "name", "must not be empty")?;
        check.ensure(
            is_run_name(&self.name),
            "name",
            &format!(
                "must be one directory name of letters, digits, '_', '-' and '.', not starting \
                 with '.' (the run directory is <out>/<name>), got {:?}",
                self.name
            ),
        )?;
        check.ensure(
            self.reference.as_deref().is_none_or(is_run_name),
            "reference",
            "must be a run's name (letters, digits, '_', '-' and '.', not starting with '.'): \
             a sibling run directory",
        )?;
        check.ensure(
            !self.seeds.is_empty(),
            "seeds",
            "must list at least one seed",
        )?;
        let mut sorted = self.seeds.clone();
        sorted.sort_unstable();
        sorted.dedup();
        check.ensure(
            sorted.len() == self.seeds.len(),
            "seeds",
            "must not repeat a seed",
        )?;
        check.ensure(
            self.scale.is_finite() && self.scale > 0.0 && self.scale <= 100.0,
            "scale",
            &format!(
                "must be a number in (0, 100] (a fraction of the thesis' length), got {}",
                self.scale
            ),
        )?;
        let keys: Vec<String> = Self::keys().iter().map(|k| format!("[{k}]")).collect();
        let (last, rest) = keys.split_last().expect("the registry lists kinds");
        check.ensure(
            self.sections().len() == 1,
            "<root>",
            &format!(
                "needs exactly one experiment section: {} or {last}",
                rest.join(", ")
            ),
        )?;
        self.experiment().validate(&check, self.scale)?;
        self.check_scale(&check)
    }

    /// The scale must leave at least one of whatever it shortens (an epoch's episodes, a
    /// unit's steps, a buffer's slots): below that the lengths would be rounded up to 1
    /// without a word, and the run would not be the figure at any scale.
    fn check_scale(&self, check: &Check<'_>) -> Result<()> {
        let shortened = self.experiment().scaled_lengths();
        for (field, length) in shortened {
            if (length as f64) * self.scale < 1.0 {
                return Err(Error::config(
                    check.file,
                    "scale",
                    format!(
                        "{} leaves less than one of `{field}` ({length} × {} = {:.3e}); the \
                         smallest scale for this config is {:.3e}",
                        self.scale,
                        self.scale,
                        length as f64 * self.scale,
                        1.0 / length as f64
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Every setting the numbers of unit `agent` (an index into the section's agents)
    /// depend on ([`crate::run::rundir::Identity::settings`]): the config as JSON without the
    /// run's name, its seed list, its reference run, the other agents' entries and whatever
    /// only draws the figures — the `report` table (which figure, its files, its title) and
    /// the agent's legend `label` and panel `group` — so that a figure may be retitled or
    /// relabelled after a run (e.g. to state a new length after `cascade extend`) and the
    /// run still resumes.
    pub fn unit_settings(&self, agent: usize) -> Result<serde_json::Value> {
        let mut v = serde_json::to_value(self)
            .map_err(|e| Error::Run(format!("cannot write config: {e}")))?;
        if let Some(top) = v.as_object_mut() {
            top.remove("name");
            top.remove("seeds");
            top.remove("reference");
            for section in top.values_mut().filter_map(|s| s.as_object_mut()) {
                section.remove("report");
                if let Some(agents) = section.get_mut("agents").and_then(|a| a.as_array_mut()) {
                    let mut mine = agents.get(agent).cloned();
                    if let Some(spec) = mine.as_mut().and_then(|m| m.as_object_mut()) {
                        spec.remove("label");
                        spec.remove("group");
                    }
                    agents.clear();
                    agents.extend(mine);
                }
            }
        }
        Ok(v)
    }

    /// The identity a checkpoint of the unit of agent `agent` (an index into the section's
    /// agents) and `seed` carries, as this version writes it (no shard recorded).
    pub fn unit_identity(&self, agent: usize, seed: u64) -> Result<Identity> {
        let name = self
            .grid()
            .and_then(|g| g.agents.get(agent).map(|(name, _)| name.clone()))
            .ok_or_else(|| Error::Run(format!("'{}' has no agent {agent}", self.name)))?;
        Ok(Identity {
            unit: format!("{name}/seed_{seed}"),
            settings: self.unit_settings(agent)?,
            version: env!("CARGO_PKG_VERSION").into(),
            shard: None,
            growable: self.growable_lengths(),
            upgrade: Some(Self::upgrade_unit_settings),
        })
    }

    /// A checkpoint's [`Self::unit_settings`] as this version writes them: read back as a
    /// config and written again, so that a field added since the checkpoint was taken holds
    /// its default (the crate's rule: a new field's default keeps the old behaviour) instead
    /// of counting as an edit. Settings that do not read as a config are returned unchanged.
    pub fn upgrade_unit_settings(settings: &serde_json::Value) -> serde_json::Value {
        let mut named = settings.clone();
        let Some(top) = named.as_object_mut() else {
            return named;
        };
        top.insert("name".into(), "unit".into());
        Self::complete_settings(top);
        serde_json::from_value::<Self>(named)
            .ok()
            .and_then(|mut cfg| {
                if cfg.sections().len() == 1 {
                    cfg.experiment_mut().resolve_agents();
                }
                cfg.unit_settings(0).ok()
            })
            .unwrap_or_else(|| settings.clone())
    }

    /// The settings of a unit (JSON pointers into [`Self::unit_settings`]) that only say how
    /// long it runs, where a longer run begins exactly as the shorter one: a unit
    /// checkpointed with a smaller value is the beginning of this one and resumes (`cascade
    /// extend`). Deep Q-learning: the epochs, and the scale under `scale_mode = "truncate"`
    /// (under `"epochs"` the scale sets every epoch's length and ε's decay). Other
    /// experiments: none (their schedules, e.g. learning-rate annealing, depend on the total).
    pub fn growable_lengths(&self) -> Vec<String> {
        self.experiment().growable_lengths()
    }

    /// This config run longer (`cascade extend`): `scale` (deep Q-learning under `scale_mode =
    /// "truncate"` only) and `epochs` (deep Q-learning: the experiment's and every agent's
    /// override), each at least its present value, so that every unit's run so far is the
    /// beginning of the longer one ([`Self::growable_lengths`]). Anything else is an error
    /// naming the option.
    pub fn extended(&self, scale: Option<f64>, epochs: Option<u64>) -> Result<Self> {
        let mut out = self.clone();
        let mut new_scale = out.scale;
        out.experiment_mut().extend(&mut new_scale, scale, epochs)?;
        out.scale = new_scale;
        out.validate("config.toml")?;
        Ok(out)
    }

    /// The config as TOML (the resolved config stored in a run directory).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::Run(format!("cannot write config: {e}")))
    }
}

/// Whether `name` can name a run directory: one path component strictly inside `--out` —
/// letters, digits, `_`, `-` and `.`, not empty and not starting with `.` (so never `.`, `..`
/// or a hidden directory), at most 255 bytes.
pub fn is_run_name(name: &str) -> bool {
    !name.is_empty()
        && name.len() <= 255
        && !name.starts_with('.')
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || "_-.".contains(c))
}
