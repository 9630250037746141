//! A toy experiment kind, compiled for the tests only: it shows what adding a kind takes —
//! this folder and one entry in the registry ([`crate::experiment`]'s `for_each_kind!`) — and
//! runs end to end through the run machinery (grid, shards, checkpoints, resume, summary).
//!
//! Two arms whose mean rewards (1 and 0, plus unit Gaussian noise) swap every
//! `switch_every` pulls; an ε-greedy agent keeps each arm's value in a Benna-Fusi chain of
//! `n_variables` (eq. 3.2–3.5; 1 variable: a plain exponential average with step
//! `learning_rate`).

use std::any::Any;
use std::path::Path;

use rand::Rng as _;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::experiment::check::Check;
use crate::experiment::kind::{Experiment, Grid, UnitArgs, scaled};
use crate::memory::{BennaFusiChain, ChainParams};
use crate::rng::{self, Rng};
use crate::run::rundir::{self, Tensor, run_dir};
use crate::run::runloop::{self, Layout, Marks, Resumable, Start, Unit};

/// The `[bandit]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BanditConfig {
    /// Pulls per unit at scale 1.
    pub pulls: u64,
    /// The arms swap every this many pulls.
    pub switch_every: u64,
    /// Step of each value update.
    pub learning_rate: f64,
    /// Probability of a random arm.
    pub epsilon: f64,
    /// A checkpoint every this many pulls.
    pub checkpoint_every: u64,
    /// The agents: each a name and its chain length.
    pub agents: Vec<BanditAgent>,
}

/// One agent of the grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BanditAgent {
    /// Name (its run directory).
    pub name: String,
    /// Variables of each value's chain.
    pub n_variables: usize,
}

/// The unit's one log.
const LAYOUT: Layout<1> = Layout {
    logs: [("pulls.csv", &["pull", "arm", "reward"])],
    tb_dir: "tb",
    checkpoint: "checkpoint.safetensors",
};

/// What a checkpoint restores besides the chains.
#[derive(Serialize, Deserialize)]
struct State {
    pull: u64,
    rng: Rng,
    pulls_len: u64,
    tb_path: String,
    tb_len: u64,
    finished: bool,
}

impl Resumable<1> for State {
    fn marks(&mut self) -> Marks<'_, 1> {
        Marks {
            csv_lens: [&mut self.pulls_len],
            tb_path: &mut self.tb_path,
            tb_len: &mut self.tb_len,
            finished: &mut self.finished,
            done: self.pull,
        }
    }
}

impl BanditConfig {
    fn pulls(&self, scale: f64) -> u64 {
        scaled(self.pulls, scale)
    }
}

/// Every variable of `chain`, deepest last.
fn chain_tensor(chain: &BennaFusiChain<f64>, values: &[f64]) -> Vec<f64> {
    let mut out = values.to_vec();
    for k in 2..=chain.params().n_variables() {
        out.extend_from_slice(chain.hidden(k));
    }
    out
}

impl Experiment for BanditConfig {
    fn validate(&self, c: &Check<'_>, _scale: f64) -> Result<()> {
        c.at_least("bandit.pulls", self.pulls, 1)?;
        c.at_least("bandit.switch_every", self.switch_every, 1)?;
        c.at_least("bandit.checkpoint_every", self.checkpoint_every, 1)?;
        c.in_range("bandit.learning_rate", self.learning_rate, 1e-6, 1.0)?;
        c.in_range("bandit.epsilon", self.epsilon, 0.0, 1.0)?;
        c.agent_names("bandit", self.agents.iter().map(|a| a.name.as_str()))?;
        for (i, a) in self.agents.iter().enumerate() {
            c.at_least(
                &format!("bandit.agents[{i}].n_variables"),
                a.n_variables as u64,
                1,
            )?;
        }
        Ok(())
    }

    fn scaled_lengths(&self) -> Vec<(String, u64)> {
        vec![("bandit.pulls".into(), self.pulls)]
    }

    fn grid(&self, scale: f64) -> Option<Grid> {
        let names = self.agents.iter().map(|a| a.name.as_str());
        Some(Grid::uniform(names, self.pulls(scale), "steps"))
    }

    fn run_unit(&self, u: &UnitArgs<'_>) -> Result<u64> {
        let total = self.pulls(u.scale);
        let n = self.agents[u.agent].n_variables;
        let params =
            ChainParams::new(n, 0.5, 1.0, false, 1.0).map_err(|e| Error::Run(e.to_string()))?;
        let mut chain = BennaFusiChain::zeros(params, 2);
        let mut values = vec![0.0f64; 2];
        let (mut st, mut unit) = match Unit::start::<State>(u.dir, &LAYOUT, u.ctl)? {
            Start::Finished => return Ok(0),
            Start::Resume(mut ck) => {
                let all = &ck.f64s["chain"];
                values.copy_from_slice(&all[..2]);
                for k in 2..=n {
                    chain
                        .hidden_mut(k)
                        .copy_from_slice(&all[2 * (k - 1)..2 * k]);
                }
                let unit = Unit::resume(u.dir, &LAYOUT, u.ctl, &mut ck.state)?;
                (ck.state, unit)
            }
            Start::Fresh => {
                let unit = Unit::create(u.dir, &LAYOUT, u.ctl)?;
                let st = State {
                    pull: 0,
                    rng: rng::stream(u.seed, "bandit"),
                    pulls_len: 0,
                    tb_path: unit.tb_path(),
                    tb_len: 0,
                    finished: false,
                };
                (st, unit)
            }
        };
        unit.progress(st.pull);
        let mut pulls_this_call = 0;
        while st.pull < total {
            let good = ((st.pull / self.switch_every) % 2) as usize;
            let arm = if st.rng.random::<f64>() < self.epsilon {
                st.rng.random_range(0..2)
            } else {
                usize::from(values[1] > values[0])
            };
            let noise: f64 =
                rand_distr::Distribution::sample(&rand_distr::StandardNormal, &mut st.rng);
            let reward = f64::from(u8::from(arm == good)) + noise;
            values[arm] += self.learning_rate * (reward - values[arm]);
            chain.step(&mut values);
            st.pull += 1;
            pulls_this_call += 1;
            unit.logs[0].row(&[st.pull as f64, arm as f64, reward].map(Some))?;
            let finished = st.pull == total;
            let interrupted = unit.interrupted();
            if finished
                || interrupted
                || runloop::crossed(self.checkpoint_every, st.pull - 1, st.pull)
            {
                let all = chain_tensor(&chain, &values);
                unit.checkpoint(&mut st, finished, &[("chain", Tensor::F64(&all))])?;
            }
            unit.progress(1);
            if interrupted || unit.stop_now(finished) {
                break;
            }
        }
        Ok(pulls_this_call)
    }

    /// `summary.json`: per agent, each seed's mean reward.
    fn figures(&self, _scale: f64, seeds: &[u64], root: &Path) -> Result<()> {
        let mut agents = Vec::new();
        for a in &self.agents {
            let mut means = Vec::new();
            for &seed in seeds {
                let path = run_dir(root, &a.name, seed).join("pulls.csv");
                let rows = rundir::read_columns(&path, &["reward"])?;
                let got: Vec<f64> = rows.iter().filter_map(|r| r[0]).collect();
                means.push(got.iter().sum::<f64>() / got.len().max(1) as f64);
            }
            agents.push(serde_json::json!({ "name": a.name, "mean_reward": means }));
        }
        rundir::write_json_atomic(
            &root.join("summary.json"),
            &serde_json::json!({ "agents": agents }),
        )
    }

    fn as_any(&self) -> &dyn Any {
        self
    }
}

#[cfg(test)]
mod tests {
    use crate::experiment::ExperimentConfig;
    use crate::run::{self, RunOptions};

    const CONFIG: &str = r#"
name = "toy"
seeds = [0, 1]
[bandit]
pulls = 400
switch_every = 100
learning_rate = 0.1
epsilon = 0.1
checkpoint_every = 50
agents = [{ name = "plain", n_variables = 1 }, { name = "chain", n_variables = 3 }]
"#;

    fn files(root: &std::path::Path) -> Vec<(String, Vec<u8>)> {
        let mut out = Vec::new();
        for agent in ["plain", "chain"] {
            for seed in [0, 1] {
                let p = root.join(format!("{agent}/seed_{seed}/pulls.csv"));
                out.push((p.display().to_string(), std::fs::read(p).unwrap()));
            }
        }
        out.push((
            "summary".into(),
            std::fs::read(root.join("summary.json")).unwrap(),
        ));
        out
    }

    #[test]
    fn a_toy_kind_runs_resumes_and_reports_through_the_one_interface() {
        let cfg = ExperimentConfig::parse(CONFIG, "toy.toml").unwrap();
        assert_eq!(cfg.key(), "bandit");
        let quiet = RunOptions {
            quiet: true,
            threads: Some(1),
            ..Default::default()
        };
        let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let whole = run::start(&cfg, a.path(), false, &quiet).unwrap();
        // Stopped after 120 pulls (checkpoint at 100), then resumed: the same bytes.
        let stopped = RunOptions {
            stop_after: Some(120),
            ..quiet.clone()
        };
        let parts = run::start(&cfg, b.path(), false, &stopped).unwrap();
        run::resume(&parts, &quiet).unwrap();
        let (x, y) = (files(&whole), files(&parts));
        assert_eq!(x.len(), y.len());
        for ((_, p), (name, q)) in x.iter().zip(&y) {
            assert!(p == q, "{name} differs after a resume");
        }
        let rows = std::fs::read_to_string(whole.join("plain/seed_0/pulls.csv")).unwrap();
        assert_eq!(rows.lines().count(), 401, "a header and one row per pull");
        // A kind without metrics is refused by `cascade report` in one sentence.
        let err = crate::analysis::summary::check(&whole)
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a continual-learning experiment"), "{err}");
        // Its errors name its fields.
        let bad = CONFIG.replace("epsilon = 0.1", "epsilon = 2.0");
        let err = ExperimentConfig::parse(&bad, "toy.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("bandit.epsilon"), "{err}");
    }
}
