//! Plans pipelines against the cache and runs what is stale. Knows nothing
//! about robots, images or tch: it runs any [`crate::kind::KindDef`] through
//! an [`Executor`].

mod execute;
mod plan;
mod preflight;
mod report;
mod slurm;

pub use execute::{Executor, LocalProcess, RunOptions, RunSummary, run};
pub use plan::{Freshness, Graph, Node, NodeId, explain, freshness, param_changes};
pub use preflight::machine_memory;
pub use report::Reporter;
pub use slurm::{Resources, Slurm, SlurmConfig};
