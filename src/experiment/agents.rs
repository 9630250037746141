//! One agent of a comparison ([`AgentEntry`]): its name, the experiment's own options for it
//! (its replay database, its switching period, …) and the hyperparameters in which it differs
//! from the section's shared table.
//!
//! The agent's own `Params` struct (its serde defaults, docs and `check()`, in the agent's
//! file) is the one definition of every hyperparameter: an agent's table is merged over the
//! shared one, top-level key by key, before the merged table is deserialised into that
//! struct ([`AgentEntry::params`]). So no spec struct copies a hyperparameter, an unknown or
//! mistyped key is refused by the struct's own `deny_unknown_fields`, and the agent's keys
//! are written back into the run's `config.toml` in the order they were given, each with the
//! value it resolved to ([`AgentEntry::resolve`]).
//!
//! ```
//! use cascade_rl::agent::ppo::{Objective, PpoParams};
//! use cascade_rl::experiment::agents::{AgentEntry, NoOptions};
//!
//! let pc: AgentEntry<NoOptions> =
//!     toml::from_str("name = \"pc\"\nobjective = \"cascade\"\nbeta = 0.5").unwrap();
//! let shared = PpoParams { learning_rate: 3e-5, ..PpoParams::default() };
//! let p = pc.params(&shared).unwrap();
//! assert_eq!((p.objective, p.cascade.beta, p.learning_rate), (Objective::Cascade, 0.5, 3e-5));
//! ```

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// One agent of a comparison; `O` holds the experiment's options for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AgentEntry<O> {
    /// Name (its run directory).
    pub name: String,
    /// The experiment's own options for this agent (they are not the agent's
    /// hyperparameters).
    #[serde(flatten)]
    pub options: O,
    /// The hyperparameters that replace the shared table's (every other key of the agent's
    /// table), in the order they were written.
    #[serde(flatten)]
    pub overrides: toml::Table,
}

/// The options of an experiment that has none per agent beyond its hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct NoOptions {}

impl<O> AgentEntry<O> {
    /// The agent's full hyperparameters: `shared` with this agent's keys replacing its
    /// top-level ones (a nested table, e.g. SAC's `refer = {}`, replaces the shared value
    /// whole). An error names the field (relative to the agent's table) and what is wrong.
    pub fn params<P: Serialize + DeserializeOwned>(
        &self,
        shared: &P,
    ) -> std::result::Result<P, (String, String)> {
        let mut merged =
            toml::Table::try_from(shared).map_err(|e| ("<shared>".to_string(), e.to_string()))?;
        for (k, v) in &self.overrides {
            merged.insert(k.clone(), v.clone());
        }
        loop {
            let err = match serde_path_to_error::deserialize(toml::Value::Table(merged.clone())) {
                Ok(p) => return Ok(p),
                Err(e) => e,
            };
            let field = err.path().to_string();
            let message = err.into_inner().message().to_string();
            // An agent key under a field's old name (an alias, e.g. `replay_size`) meets the
            // shared value under its new one: the agent's wins.
            if let Some(dup) = message
                .strip_prefix("duplicate field `")
                .and_then(|m| m.strip_suffix('`'))
                && !self.overrides.contains_key(dup)
                && merged.remove(dup).is_some()
            {
                continue;
            }
            return Err((if field == "." { String::new() } else { field }, message));
        }
    }

    /// [`Self::params`] for a run that has been validated already: an error (which
    /// validation would have reported) names the agent.
    pub fn run_params<P: Serialize + DeserializeOwned>(&self, shared: &P) -> Result<P> {
        self.params(shared)
            .map_err(|(f, m)| Error::Run(format!("agent '{}': {f}: {m}", self.name)))
    }

    /// Write each key of the agent's table out as the value it resolves to (a nested table in
    /// full, e.g. SAC's `refer = {}` as the three values it stands for; a number as its field's
    /// type, an `f32` as its shortest decimal), so that the run's `config.toml` and its units'
    /// settings say what ran, and a checkpoint's settings, resolved the same way, compare
    /// equal to the config's whichever form either was written in. Keys that are not fields
    /// of the resolved struct (an old name read through an alias) are kept as given; a table
    /// that does not resolve (which validation reports) is left alone.
    pub fn resolve<P: Serialize + DeserializeOwned>(&mut self, shared: &P) {
        // Through TOML text, not `toml::Table::try_from`: that widens an `f32` to the `f64`
        // nearest it (0.2 → 0.20000000298023224); the text holds its shortest form.
        let Some(full) = self
            .params(shared)
            .ok()
            .and_then(|p| toml::to_string(&p).ok())
            .and_then(|text| text.parse::<toml::Table>().ok())
        else {
            return;
        };
        for (k, v) in self.overrides.iter_mut() {
            if let Some(r) = full.get(k) {
                *v = r.clone();
            }
        }
    }

    /// Whether the agent's table sets `key` itself.
    pub fn sets(&self, key: &str) -> bool {
        self.overrides.contains_key(key)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::ppo::{Objective, PpoParams};
    use crate::memory::policy::KlDirection;

    #[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
    struct Opts {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        switch_every: Option<u64>,
    }

    fn entry(text: &str) -> AgentEntry<Opts> {
        toml::from_str(text).unwrap()
    }

    #[test]
    fn resolve_writes_each_given_key_as_its_resolved_value() {
        let mut a = entry("name = \"kl\"\nbeta = 5\nlr = 1e-3\nhorizon = 64");
        a.resolve(&PpoParams::default());
        // An integer becomes its field's float; an alias is kept as given; order is kept.
        let keys: Vec<&str> = a.overrides.keys().map(|k| k.as_str()).collect();
        assert_eq!(keys, ["beta", "lr", "horizon"]);
        assert_eq!(a.overrides["beta"], toml::Value::Float(5.0));
        assert_eq!(a.overrides["lr"], toml::Value::Float(1e-3));
        assert_eq!(a.overrides["horizon"], toml::Value::Integer(64));
        // An f32 field read from its f64-widened form (an old checkpoint's settings) resolves
        // to its shortest decimal, as the config's own 0.2 does.
        let mut widened = entry("name = \"c\"\nclip_range = 0.20000000298023224");
        let mut plain = entry("name = \"c\"\nclip_range = 0.2");
        widened.resolve(&PpoParams::default());
        plain.resolve(&PpoParams::default());
        assert_eq!(widened.overrides["clip_range"], toml::Value::Float(0.2));
        assert_eq!(widened, plain);
        let again = a.clone();
        a.resolve(&PpoParams::default());
        assert_eq!(a, again);
    }

    #[test]
    fn overrides_replace_the_shared_keys_and_leave_the_rest() {
        let a = entry("name = \"kl\"\nobjective = \"fixed_kl\"\nbeta = 5\nswitch_every = 7");
        assert_eq!(a.options.switch_every, Some(7));
        assert!(a.sets("beta") && !a.sets("switch_every") && !a.sets("name"));
        let shared = PpoParams {
            horizon: 512,
            ..PpoParams::default()
        };
        let p = a.params(&shared).unwrap();
        assert_eq!(p.objective, Objective::FixedKl);
        assert_eq!(p.cascade.beta, 5.0);
        assert_eq!(p.horizon, 512);
        assert_eq!(p.cascade.own_direction, KlDirection::NewOld);
    }

    #[test]
    fn an_unknown_or_mistyped_key_is_named() {
        let (f, m) = entry("name = \"a\"\nbetta = 1.0")
            .params(&PpoParams::default())
            .unwrap_err();
        assert!(m.contains("unknown field `betta`"), "{f}: {m}");
        let (f, m) = entry("name = \"a\"\nhorizon = \"long\"")
            .params(&PpoParams::default())
            .unwrap_err();
        assert_eq!(f, "horizon", "{m}");
    }

    #[test]
    fn an_old_name_in_the_agent_table_replaces_the_shared_value() {
        let p = entry("name = \"a\"\nlr = 1e-5")
            .params(&PpoParams::default())
            .unwrap();
        assert_eq!(p.learning_rate, 1e-5);
        let (f, m) = entry("name = \"a\"\nlr = 1e-5\nlearning_rate = 1e-4")
            .params(&PpoParams::default())
            .unwrap_err();
        assert!(m.contains("duplicate field"), "{f}: {m}");
    }

    #[test]
    fn the_agent_table_is_written_back_as_given() {
        let text = "name = \"pc\"\nobjective = \"cascade\"\nbeta = 0.5\nn_policies = 4\n";
        assert_eq!(toml::to_string(&entry(text)).unwrap(), text);
    }
}
