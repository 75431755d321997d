//! A run's description: every setting of one bring-up (`mast train`,
//! `mast up`, each `mast eval` job) resolved once into one TOML table and
//! written to one file that every service of the run is started with
//! (`--config FILE`), instead of a command line of per-key `--set`s.
//!
//! The layers, later ones winning (docs/configuration.md, "One
//! description of a run"):
//!
//! 1. the settings the launcher chooses that a user may change
//!    ([`RunDescription::default_to`]: the policy's lead over the learner,
//!    the learner's threads);
//! 2. the user's `--config` file, the `MAST_<SECTION>__<KEY>` environment
//!    and `--set`s, as a service merges them ([`mast_bus::config::merged_settings`]);
//! 3. the settings every service must agree on ([`RunDescription::agree`]:
//!    the variant, the camera the model reads, the envs, ...).
//!
//! Each service's own defaults fill in what the file leaves out. The
//! launcher takes the setting variables out of its children's environment
//! (they are in the file already, and in a child they would override the
//! agreed settings).

use anyhow::Context;
use std::path::{Path, PathBuf};

/// The file name of a run's description in its run directory.
pub const FILE_NAME: &str = "run.toml";

/// Every setting of one run, as the TOML table its services read.
#[derive(Debug, Clone, PartialEq)]
pub struct RunDescription {
    table: toml::Table,
}

impl RunDescription {
    /// The user's layer: `config`, the environment and `sets`, with the
    /// run id and the namespace.
    pub fn resolve(
        config: Option<&Path>,
        sets: &[String],
        run_id: &str,
        namespace: &str,
    ) -> anyhow::Result<RunDescription> {
        let args = mast_bus::CommonArgs {
            config: config.map(Path::to_path_buf),
            set: sets.to_vec(),
            run_id: Some(run_id.to_string()),
            namespace: Some(namespace.to_string()),
            ..Default::default()
        };
        let table = mast_bus::config::merged_settings(&args)?;
        Ok(RunDescription { table })
    }

    /// `KEY=VALUE` settings the user's layer may change: each is kept only
    /// where the description does not hold its key yet.
    pub fn default_to(&mut self, settings: &[String]) -> anyhow::Result<()> {
        for s in settings {
            mast_bus::config::set(&mut self.table, s, true)?;
        }
        Ok(())
    }

    /// `KEY=VALUE` settings every service must agree on: they win over
    /// what the description holds.
    pub fn agree(&mut self, settings: &[String]) -> anyhow::Result<()> {
        for s in settings {
            mast_bus::config::set(&mut self.table, s, false)?;
        }
        Ok(())
    }

    /// The value at a dotted key (`sim.num_envs`), if set.
    pub fn get(&self, key: &str) -> Option<&toml::Value> {
        let mut parts = key.split('.');
        let mut at = self.table.get(parts.next()?)?;
        for p in parts {
            at = at.as_table()?.get(p)?;
        }
        Some(at)
    }

    /// The run id every message of the run is stamped with.
    pub fn run_id(&self) -> &str {
        self.get("run_id")
            .and_then(toml::Value::as_str)
            .unwrap_or("run")
    }

    /// The description as the file holds it.
    pub fn to_toml(&self) -> String {
        format!(
            "# The description of run {:?}: every service of the run is started\n\
             # with this file (--config); see docs/configuration.md,\n\
             # \"One description of a run\". Their defaults fill in the rest.\n\n{}",
            self.run_id(),
            toml::to_string_pretty(&self.table).unwrap_or_default()
        )
    }

    /// Writes the description to `path` (its directory made if missing).
    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("cannot make {}", dir.display()))?;
        }
        std::fs::write(path, self.to_toml())
            .with_context(|| format!("cannot write the run description {}", path.display()))
    }

    /// The description in a file of a new temporary directory, for a
    /// service asked about the run before it starts (`print-config`,
    /// `interface`); the directory goes when the returned guard drops.
    pub fn write_temporary(&self) -> anyhow::Result<(tempfile::TempDir, PathBuf)> {
        let dir = tempfile::Builder::new()
            .prefix("mast-run-")
            .tempdir()
            .context("cannot make a temporary directory for the run description")?;
        let path = dir.path().join(FILE_NAME);
        self.write(&path)?;
        Ok((dir, path))
    }
}

/// A command for a child of the launcher: `program` without this
/// process's setting variables ([`mast_bus::config::is_setting_variable`])
/// in its environment. The run's description holds them already, and in
/// the child they would win over its agreed settings.
pub fn child_command(program: &Path) -> std::process::Command {
    let mut cmd = std::process::Command::new(program);
    for (k, _) in std::env::vars_os() {
        if k.to_str()
            .is_some_and(mast_bus::config::is_setting_variable)
        {
            cmd.env_remove(k);
        }
    }
    cmd
}

impl RunDescription {
    /// Runs `binary --config RUN subcommand` with this description in a
    /// temporary file and returns what it printed: a service asked about
    /// the run before anything starts (`print-config`, `interface`).
    pub fn ask(&self, binary: &Path, subcommand: &str) -> anyhow::Result<std::process::Output> {
        let (_dir, file) = self.write_temporary()?;
        child_command(binary)
            .arg("--config")
            .arg(&file)
            .arg(subcommand)
            .stdin(std::process::Stdio::null())
            .output()
            .map_err(|e| anyhow::anyhow!("cannot run {} {subcommand}: {e}", binary.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sets(s: &[&str]) -> Vec<String> {
        s.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn defaults_give_way_to_the_user_and_the_user_to_the_agreed_settings() {
        let dir = tempfile::tempdir().unwrap();
        let user = dir.path().join("user.toml");
        std::fs::write(&user, "[policy]\nmax_actions_per_version = 8\n").unwrap();
        let mut run =
            RunDescription::resolve(Some(&user), &sets(&["sim.num_envs=9"]), "r7", "ns").unwrap();
        run.default_to(&sets(&[
            "policy.max_actions_per_version=64",
            "trainer.threads=1",
        ]))
        .unwrap();
        run.agree(&sets(&["sim.num_envs=4", "policy.variant=\"mast\""]))
            .unwrap();
        let int = |k: &str| run.get(k).and_then(toml::Value::as_integer);
        // The user's file beats the launcher's default; the agreed envs
        // beat the user's --set.
        assert_eq!(int("policy.max_actions_per_version"), Some(8));
        assert_eq!(int("trainer.threads"), Some(1));
        assert_eq!(int("sim.num_envs"), Some(4));
        assert_eq!(run.run_id(), "r7");
        assert_eq!(
            run.get("bus.namespace").and_then(toml::Value::as_str),
            Some("ns")
        );
        assert_eq!(run.get("sim.nothing"), None);

        // What is written reads back as the same table.
        let file = dir.path().join("out").join(FILE_NAME);
        run.write(&file).unwrap();
        let back = RunDescription::resolve(Some(&file), &[], "r7", "ns").unwrap();
        assert_eq!(back, run);
    }

    #[test]
    fn a_setting_no_service_reads_is_refused() {
        let err = RunDescription::resolve(None, &sets(&["mappr.radius=8"]), "r", "mast")
            .unwrap_err()
            .to_string();
        assert!(err.contains("did you mean `mapper`?"), "{err}");
        let mut run = RunDescription::resolve(None, &[], "r", "mast").unwrap();
        assert!(run.agree(&sets(&["polcy.seed=1"])).is_err());
    }
}
