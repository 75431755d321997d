//! `mast train --dry-run`: what a run of these settings will cost before
//! anything starts, from the cost model (docs/performance.md). The fit is
//! `scripts/cost-model fit`'s `fit.json`, compiled in from
//! docs/data/cost-model: per variant and service, CPU-ms per env step as
//! `a + b / envs`; the run's env-steps/s is what the cores give at the
//! measured busy share, or the one-thread learner's rate when that is lower.

use mast_model::{Preset, Variant};
use serde::Deserialize;
use std::collections::BTreeMap;

/// The fitted cost model of the machine it was measured on.
const FIT: &str = include_str!("../docs/data/cost-model/fit.json");

/// `fit.json`.
#[derive(Debug, Clone, Deserialize)]
pub struct CostModel {
    /// Cores of the machine the fit was measured on.
    pub cores: usize,
    pub variants: BTreeMap<String, VariantFit>,
}

/// One variant's fit.
#[derive(Debug, Clone, Deserialize)]
pub struct VariantFit {
    /// The cores' mean busy share over its fitted runs: how well its
    /// pipeline keeps them fed (a mapper in the chain leaves more idle).
    pub busy: f64,
    /// Per service: `[a, b]` of `ms = a + b / envs`.
    pub ms: BTreeMap<String, [f64; 2]>,
}

/// What a run is predicted to cost.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// CPU-ms per env step, per service, in the model's order.
    pub ms: Vec<(String, f64)>,
    pub env_steps_per_s: f64,
    /// Whether the learner (one thread) bounds the rate, not the cores.
    pub learner_bound: bool,
}

impl CostModel {
    /// The fit compiled into this binary.
    pub fn builtin() -> Result<CostModel, String> {
        serde_json::from_str(FIT).map_err(|e| format!("docs/data/cost-model/fit.json: {e}"))
    }

    /// The prediction for `variant` at `envs` envs on `cores` cores; an
    /// error naming what the model covers when it does not cover this.
    pub fn predict(
        &self,
        variant: Variant,
        preset: Preset,
        envs: u32,
        cores: usize,
    ) -> Result<Prediction, String> {
        let covered = || self.variants.keys().cloned().collect::<Vec<_>>().join(", ");
        if preset != Preset::Cpu {
            return Err(format!(
                "the cost model is fitted on the cpu preset only (variants {})",
                covered()
            ));
        }
        let fit = self.variants.get(&variant.to_string()).ok_or_else(|| {
            format!(
                "the cost model has no fit for {variant} (it has {})",
                covered()
            )
        })?;
        let envs = envs.max(1) as f64;
        let mut ms: Vec<(String, f64)> = fit
            .ms
            .iter()
            .map(|(s, [a, b])| (s.clone(), (a + b / envs).max(0.0)))
            .collect();
        // The loop's order, as `mast train`'s closing line has it.
        ms.sort_by_key(|(s, _)| crate::train::loop_position(s));
        let total: f64 = ms.iter().map(|(_, m)| m).sum();
        let learner = ms
            .iter()
            .find(|(s, _)| s == "trainer")
            .map_or(0.0, |(_, m)| *m);
        let by_cores = 1000.0 * cores as f64 * fit.busy / total.max(1e-9);
        let by_learner = if learner > 0.0 {
            1000.0 / learner
        } else {
            f64::INFINITY
        };
        Ok(Prediction {
            ms,
            env_steps_per_s: by_cores.min(by_learner),
            learner_bound: by_learner < by_cores,
        })
    }
}

/// The lines `mast train --dry-run` prints for a run of `steps` env steps.
pub fn dry_run_lines(
    model: &CostModel,
    variant: Variant,
    preset: Preset,
    envs: u32,
    steps: u64,
    cores: usize,
) -> Result<Vec<String>, String> {
    let p = model.predict(variant, preset, envs, cores)?;
    let secs = steps as f64 / p.env_steps_per_s;
    Ok(vec![
        format!(
            "mast train --dry-run: {variant}, {envs} envs, {steps} env steps on {cores} cores"
        ),
        format!(
            "predicted CPU-ms per env step: {}",
            crate::train::ms_per_service(&p.ms)
        ),
        format!(
            "predicted {:.0} env-steps/s ({}), {} for the run, start-up and evaluation not included",
            p.env_steps_per_s,
            if p.learner_bound {
                "the one-thread learner bounds it"
            } else {
                "the cores bound it"
            },
            human(secs)
        ),
        format!(
            "(cost model: docs/performance.md, fitted with configs/tiny.toml on a {}-core machine; within ±20 % there on settings it was not fitted on)",
            model.cores
        ),
    ])
}

fn human(secs: f64) -> String {
    if secs < 90.0 {
        format!("{secs:.0} s")
    } else if secs < 5400.0 {
        format!("{:.0} min", secs / 60.0)
    } else {
        format!("{:.1} h", secs / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> CostModel {
        serde_json::from_str(
            r#"{"cores": 2, "variants": {"rgbd": {"busy": 0.9, "ms": {
                "sim": [1.0, 0.0], "policy": [0.5, 2.0], "trainer": [1.5, 0.0]}}}}"#,
        )
        .unwrap()
    }

    #[test]
    fn the_rate_is_the_cores_share_or_the_learner_whichever_is_lower() {
        let m = model();
        // 4 envs: 1.0 + (0.5 + 0.5) + 1.5 = 3.5 ms; 2 cores at 90 %: 514/s;
        // the learner alone would do 667/s.
        let p = m.predict(Variant::Rgbd, Preset::Cpu, 4, 2).unwrap();
        assert!((p.env_steps_per_s - 1800.0 / 3.5).abs() < 1e-9, "{p:?}");
        assert!(!p.learner_bound);
        // 8 cores: the learner's 667/s bounds it.
        let p = m.predict(Variant::Rgbd, Preset::Cpu, 4, 8).unwrap();
        assert!((p.env_steps_per_s - 1000.0 / 1.5).abs() < 1e-9, "{p:?}");
        assert!(p.learner_bound);
    }

    #[test]
    fn settings_outside_the_fit_are_refused_with_what_it_covers() {
        let m = model();
        let e = m.predict(Variant::Mast, Preset::Cpu, 4, 2).unwrap_err();
        assert!(e.contains("no fit for mast") && e.contains("rgbd"), "{e}");
        let e = m.predict(Variant::Rgbd, Preset::Paper, 4, 2).unwrap_err();
        assert!(e.contains("cpu preset only"), "{e}");
    }

    #[test]
    fn the_builtin_fit_covers_the_main_variants() {
        let m = CostModel::builtin().unwrap();
        for v in [Variant::Rgbd, Variant::RgbdOcc, Variant::Mast] {
            let p = m.predict(v, Preset::Cpu, 4, m.cores).unwrap();
            assert!(
                p.env_steps_per_s.is_finite() && p.env_steps_per_s > 0.0,
                "{v}: {p:?}"
            );
        }
        let lines = dry_run_lines(&m, Variant::Mast, Preset::Cpu, 4, 20_000, 2).unwrap();
        assert!(lines[2].starts_with("predicted "), "{lines:?}");
    }
}
