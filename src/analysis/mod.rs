//! Reading run directories: continual-learning metrics, statistics over seeds, reports and the
//! plotting primitives the experiments' figures are drawn with.
//!
//! | module | what |
//! | --- | --- |
//! | [`stats`] | mean ± s.d. over seeds |
//! | [`claims`] | the thesis' claims as checked statements over run directories: the ledger |
//! | [`cl_metrics`] | continual-learning metrics over evaluation curves, bootstrap intervals over seeds |
//! | [`partial`] | how far each unit of an unfinished run got; what its figures and reports measure |
//! | [`report`] | the metrics' tables (Markdown, CSV, JSON, HTML) |
//! | [`summary`] | a run directory's metrics from its `summary.json`, through its kind |
//! | [`metrics`] | helpers the kinds' metrics are made with: per-seed series, horizons, rows |
//! | [`plot`] | PNG + SVG figures, the reduced-scale note |
//! | [`curves`] | step-indexed learning curves: binning, last tenth, horizons |

pub mod cl_metrics;
pub mod claims;
pub mod curves;
pub mod metrics;
pub mod partial;
pub mod plot;
pub mod report;
pub mod stats;
pub mod summary;
