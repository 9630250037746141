//! Experiment configs: TOML files deserialised with serde, unknown fields rejected, every
//! error reported on one line with the file, the dotted field path and what was expected.
//!
//! A config names the experiment, its seeds and scale, and holds exactly one experiment
//! section (`[gridworld]`, `[effective_lr]`, …); each section's defaults are the thesis'
//! settings, so a config only states what it changes.

use std::path::Path;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::experiment::continual_sac::ContinualSacConfig;
use crate::experiment::deep_q::{DeepQConfig, ScaleMode};
use crate::experiment::effective_lr::EffectiveLrConfig;
use crate::experiment::gridworld::GridworldConfig;
use crate::experiment::policy_consolidation::PolicyConsolidationConfig;
use crate::experiment::replay_ages::ReplayAgesConfig;
use crate::experiment::self_play::SelfPlayConfig;

/// A whole experiment file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// Name of the experiment; its run directory is `<out>/<name>`.
    pub name: String,
    /// One run per seed (per agent); each seed derives every random stream of its run.
    #[serde(default = "default_seeds")]
    pub seeds: Vec<u64>,
    /// Fraction of the thesis' length to run (1 = full scale); each experiment says what it
    /// shortens. Figures made at a scale below 1 say so on the figure.
    #[serde(default = "one")]
    pub scale: f64,
    /// The run that forward transfer is measured against (e.g. the single-task run), by its
    /// name: a sibling run directory under the same `--out`. `cascade report --reference`
    /// overrides it; not part of any unit's identity (it changes no result).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<String>,
    /// Tabular Q(λ) in the grid world (§3.3.1, Fig 3.2–3.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gridworld: Option<GridworldConfig>,
    /// Effective learning rates of the Benna-Fusi chain versus OGD (§3.8, Fig 3.12).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub effective_lr: Option<EffectiveLrConfig>,
    /// Ages of stored experiences in FIFO, reservoir and MTR buffers (§5.3, Fig 5.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub replay_ages: Option<ReplayAgesConfig>,
    /// Soft Q-learning agents on CartPole / Catcher (§3.3.2–3.3.3, §3.7, Fig 3.4–3.11).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub deep_q: Option<DeepQConfig>,
    /// SAC with a replay database under changing gravity (§5.2–5.4, Fig 5.4–5.8).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub continual_sac: Option<ContinualSacConfig>,
    /// PPO and policy consolidation on alternating or single MuJoCo tasks (§4.4.1, Fig
    /// 4.2, 4.4–4.6).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_consolidation: Option<PolicyConsolidationConfig>,
    /// PPO and policy consolidation in RoboSumo self-play (§4.4.2, Fig 4.3).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub self_play: Option<SelfPlayConfig>,
}

fn default_seeds() -> Vec<u64> {
    vec![0, 1, 2]
}

fn one() -> f64 {
    1.0
}

/// Which experiment a config holds.
#[derive(Debug, Clone, Copy)]
pub enum Kind<'a> {
    /// `[gridworld]`.
    Gridworld(&'a GridworldConfig),
    /// `[effective_lr]`.
    EffectiveLr(&'a EffectiveLrConfig),
    /// `[replay_ages]`.
    ReplayAges(&'a ReplayAgesConfig),
    /// `[deep_q]`.
    DeepQ(&'a DeepQConfig),
    /// `[continual_sac]`.
    ContinualSac(&'a ContinualSacConfig),
    /// `[policy_consolidation]`.
    PolicyConsolidation(&'a PolicyConsolidationConfig),
    /// `[self_play]`.
    SelfPlay(&'a SelfPlayConfig),
}

impl ExperimentConfig {
    /// Read and validate a config file.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parse and validate config text; `file` names it in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self> {
        let cfg: Self = parse_toml(text, file)?;
        cfg.validate(file)?;
        Ok(cfg)
    }

    /// The experiment section.
    pub fn kind(&self) -> Kind<'_> {
        self.sections()
            .into_iter()
            .next()
            .expect("validate() ensures exactly one section")
    }

    /// Every experiment section present (a valid config has exactly one).
    fn sections(&self) -> Vec<Kind<'_>> {
        let mut found = Vec::new();
        if let Some(x) = &self.gridworld {
            found.push(Kind::Gridworld(x));
        }
        if let Some(x) = &self.effective_lr {
            found.push(Kind::EffectiveLr(x));
        }
        if let Some(x) = &self.replay_ages {
            found.push(Kind::ReplayAges(x));
        }
        if let Some(x) = &self.deep_q {
            found.push(Kind::DeepQ(x));
        }
        if let Some(x) = &self.continual_sac {
            found.push(Kind::ContinualSac(x));
        }
        if let Some(x) = &self.policy_consolidation {
            found.push(Kind::PolicyConsolidation(x));
        }
        if let Some(x) = &self.self_play {
            found.push(Kind::SelfPlay(x));
        }
        found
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
        check.ensure(
            self.sections().len() == 1,
            "<root>",
            "needs exactly one experiment section: [gridworld], [effective_lr], [replay_ages], \
             [deep_q], [continual_sac], [policy_consolidation] or [self_play]",
        )?;
        match self.kind() {
            Kind::Gridworld(g) => g.validate(&check),
            Kind::EffectiveLr(e) => e.validate(&check),
            Kind::ReplayAges(r) => r.validate(&check, self.scale),
            Kind::DeepQ(d) => d.validate(&check),
            Kind::ContinualSac(c) => c.validate(&check),
            Kind::PolicyConsolidation(p) => p.validate(&check),
            Kind::SelfPlay(p) => p.validate(&check),
        }?;
        self.check_scale(&check)
    }

    /// The scale must leave at least one of whatever it shortens (an epoch's episodes, a
    /// unit's steps, a buffer's slots): below that the lengths would be rounded up to 1
    /// without a word, and the run would not be the figure at any scale.
    fn check_scale(&self, check: &Check<'_>) -> Result<()> {
        let shortened: Vec<(String, u64)> = match self.kind() {
            Kind::Gridworld(g) => vec![(
                "gridworld.schedule.episodes_per_epoch".into(),
                g.schedule.episodes_per_epoch,
            )],
            Kind::EffectiveLr(_) => Vec::new(),
            Kind::ReplayAges(r) => vec![
                ("replay_ages.capacity".into(), r.capacity as u64),
                ("replay_ages.insertions".into(), r.insertions),
            ],
            Kind::DeepQ(d) => d.scaled_lengths(),
            Kind::ContinualSac(c) => vec![("continual_sac.total_steps".into(), c.total_steps)],
            Kind::PolicyConsolidation(p) => {
                vec![("policy_consolidation.total_steps".into(), p.total_steps)]
            }
            Kind::SelfPlay(p) => vec![("self_play.total_steps".into(), p.total_steps)],
        };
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
        // Settings drop the figure's table, which a deep-Q config requires: a placeholder
        // (dropped again below) lets them read back.
        if let Some(deep) = top.get_mut("deep_q").and_then(|d| d.as_object_mut()) {
            deep.entry("report")
                .or_insert_with(|| serde_json::json!({ "kind": "relearn", "figures": [] }));
        }
        serde_json::from_value::<Self>(named)
            .ok()
            .and_then(|cfg| cfg.unit_settings(0).ok())
            .unwrap_or_else(|| settings.clone())
    }

    /// The settings of a unit (JSON pointers into [`Self::unit_settings`]) that only say how
    /// long it runs, where a longer run begins exactly as the shorter one: a unit
    /// checkpointed with a smaller value is the beginning of this one and resumes (`cascade
    /// extend`). Deep Q-learning: the epochs, and the scale under `scale_mode = "truncate"`
    /// (under `"epochs"` the scale sets every epoch's length and ε's decay). Other
    /// experiments: none (their schedules, e.g. learning-rate annealing, depend on the total).
    pub fn growable_lengths(&self) -> Vec<String> {
        let Kind::DeepQ(d) = self.kind() else {
            return Vec::new();
        };
        let mut paths = vec![
            "/deep_q/epochs".to_string(),
            "/deep_q/agents/0/epochs".into(),
        ];
        if d.scale_mode == ScaleMode::Truncate {
            paths.push("/scale".into());
        }
        paths
    }

    /// This config run longer (`cascade extend`): `scale` (deep Q-learning under `scale_mode =
    /// "truncate"` only) and `epochs` (deep Q-learning: the experiment's and every agent's
    /// override), each at least its present value, so that every unit's run so far is the
    /// beginning of the longer one ([`Self::growable_lengths`]). Anything else is an error
    /// naming the option.
    pub fn extended(&self, scale: Option<f64>, epochs: Option<u64>) -> Result<Self> {
        let bad = |option: &str, message: String| Error::config("<command line>", option, message);
        let Kind::DeepQ(d) = self.kind() else {
            return Err(bad(
                "extend",
                "only deep Q-learning runs (Fig 3.4–3.11) can be extended: the other \
                 experiments' schedules depend on their total length"
                    .into(),
            ));
        };
        if scale.is_none() && epochs.is_none() {
            return Err(bad(
                "extend",
                "nothing to extend: give --scale or --epochs".into(),
            ));
        }
        let mut out = self.clone();
        if let Some(s) = scale {
            if d.scale_mode != ScaleMode::Truncate {
                return Err(bad(
                    "--scale",
                    format!(
                        "under deep_q.scale_mode = \"epochs\" the scale sets every epoch's \
                         length and ε's decay, so a run at another scale begins differently; \
                         lengthen this one with --epochs (the scale stays {})",
                        self.scale
                    ),
                ));
            }
            if s.is_nan() || s < self.scale {
                return Err(bad(
                    "--scale",
                    format!(
                        "must be at least the run's scale {} (a run is lengthened, never \
                         shortened), got {s}",
                        self.scale
                    ),
                ));
            }
            out.scale = s;
        }
        if let Some(n) = epochs {
            let dq = out.deep_q.as_mut().expect("a deep_q config");
            let most = dq
                .agents
                .iter()
                .filter_map(|a| a.epochs)
                .fold(dq.epochs, u64::max);
            if n < most {
                return Err(bad(
                    "--epochs",
                    format!(
                        "must be at least the run's {most} epochs (a run is lengthened, never \
                         shortened), got {n}"
                    ),
                ));
            }
            dq.epochs = n;
            for a in &mut dq.agents {
                if a.epochs.is_some() {
                    a.epochs = Some(n);
                }
            }
        }
        out.validate("config.toml")?;
        Ok(out)
    }

    /// The config as TOML (the resolved config stored in a run directory).
    pub fn to_toml(&self) -> Result<String> {
        toml::to_string_pretty(self).map_err(|e| Error::Run(format!("cannot write config: {e}")))
    }
}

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
