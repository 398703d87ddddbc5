//! A suite's compared stage across its variants, as its kind declares it
//! should be compared (`KindDef::comparison`): the figures and table `don
//! suite` writes, and the same table for `don view`.

use crate::cache::{Cache, Provenance};
use crate::kind::{Registry, SuiteComparison};
use crate::spec::Suite;
use don_eval::suite::{Table, VariantResult};
use std::path::Path;

/// The variants whose artifact of the compared stage is published with
/// what its comparison reads, in suite order.
pub struct Comparison {
    pub stage: String,
    pub how: SuiteComparison,
    pub results: Vec<VariantResult>,
}

/// The comparison of `suite.compare`; none without one, when its kind is not
/// compared, or without any variant's result. `provenance(variant, stage)` is
/// the published artifact of that variant's stage.
pub fn comparison(
    suite: &Suite,
    registry: &Registry,
    cache: &Cache,
    provenance: impl Fn(usize, &str) -> Option<Provenance>,
) -> Option<Comparison> {
    let compare = suite.compare.as_ref()?;
    let kind =
        suite.variants.iter().flat_map(|v| &v.pipeline.stages).find(|s| &s.name == compare)?.kind;
    let how = registry.get(kind)?.comparison?;
    let results: Vec<_> = suite
        .variants
        .iter()
        .enumerate()
        .filter_map(|(pi, v)| provenance(pi, compare).map(|p| (v, p)))
        .filter(|(_, p)| cache.artifact_path(&p.key).join(how.reads().path()).exists())
        .map(|(v, p)| VariantResult {
            name: v.name.clone(),
            dir: cache.artifact_path(&p.key),
            digest: p.digest.clone(),
        })
        .collect();
    (!results.is_empty()).then(|| Comparison { stage: compare.clone(), how, results })
}

impl Comparison {
    /// Writes the figures into `out`; returns the table in markdown (summary.md's).
    pub fn write(&self, title: &str, out: &Path) -> anyhow::Result<String> {
        match self.how {
            SuiteComparison::Matches => don_eval::suite::compare(&self.results, title, out),
            SuiteComparison::Grasps => don_eval::grasp::compare(&self.results, title, out),
        }
    }

    /// The table [`Comparison::write`] returns, as cells.
    pub fn table(&self) -> anyhow::Result<Table> {
        match self.how {
            SuiteComparison::Matches => don_eval::suite::table(&self.results),
            SuiteComparison::Grasps => don_eval::grasp::table(&self.results),
        }
    }
}
