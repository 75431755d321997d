//! The learner thread: it owns the network, takes each finished rollout,
//! runs the PPO update on it ([`Learner::update`]) and hands back the new
//! ONNX model, saving checkpoints and model snapshots on the way. The bus
//! loop (`service.rs`) never waits for it: it hands a rollout over when
//! the thread is idle and takes the result when it comes, collecting the
//! next rollout meanwhile.

use crate::checkpoint::{self, CheckpointState};
use crate::ppo::{Learner, Rollout, UpdateStats};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What the learner thread sends back after an update.
pub struct Updated {
    pub stats: UpdateStats,
    /// The updated model, as ONNX.
    pub model: Vec<u8>,
    /// Wall time of the update, export and saving.
    pub seconds: f64,
    /// The checkpoint written after this update, if one was due.
    pub checkpoint: Option<PathBuf>,
}

/// What the learner thread writes to disk, and how often.
pub struct Saving {
    /// Checkpoints go under it (`update-NNNNNN/`).
    pub checkpoints: PathBuf,
    /// A checkpoint every this many updates (and after the last).
    pub every: u64,
    /// Checkpoints kept ([`checkpoint::prune`]).
    pub keep: usize,
    /// A model snapshot every this many updates (0: none) into `models`.
    pub models_every: u64,
    pub models: PathBuf,
    /// The trainer's configuration, stored in each checkpoint.
    pub config: serde_json::Value,
    /// The run's budget (`trainer.total_steps`): a checkpoint is written
    /// after the update that reaches it.
    pub total_steps: u64,
}

/// The running learner thread (see the module doc).
pub struct LearnerThread {
    jobs: flume::Sender<(Rollout, u64)>,
    done: flume::Receiver<Result<Updated, String>>,
    handle: std::thread::JoinHandle<()>,
}

impl LearnerThread {
    /// Starts the thread with `learner`, whose run has taken `env_steps`
    /// env steps so far (a resumed run's count).
    pub fn spawn(
        learner: Learner,
        saving: Saving,
        env_steps: u64,
    ) -> std::io::Result<LearnerThread> {
        // One rollout in flight and one result: the loop hands over the
        // next rollout only after it took the last result.
        let (jobs, job_rx) = flume::bounded::<(Rollout, u64)>(1);
        let (done_tx, done) = flume::bounded::<Result<Updated, String>>(1);
        let handle = std::thread::Builder::new()
            .name("learner".into())
            .spawn(move || {
                let mut learner = learner;
                let mut env_steps = env_steps;
                for (rollout, episodes) in job_rx.iter() {
                    env_steps += (rollout.steps * rollout.envs) as u64;
                    let result = update(&mut learner, &rollout, &saving, env_steps, episodes);
                    if done_tx.send(result).is_err() {
                        break;
                    }
                }
            })?;
        Ok(LearnerThread { jobs, done, handle })
    }

    /// Hands `rollout` over, with the run's episode count so far (for the
    /// checkpoint). `false` when the thread has stopped.
    pub async fn submit(&self, rollout: Rollout, episodes: u64) -> bool {
        self.jobs.send_async((rollout, episodes)).await.is_ok()
    }

    /// The next update's result; `Err` with a reason when the update
    /// failed, or when the thread has stopped.
    pub async fn finished(&self) -> Result<Updated, String> {
        match self.done.recv_async().await {
            Ok(r) => r.map_err(|e| format!("update failed: {e}")),
            Err(_) => Err("the learner thread stopped".into()),
        }
    }

    /// Lets the thread finish its update, if one runs, and waits for it.
    pub fn stop(self) {
        drop(self.jobs);
        let _ = self.handle.join();
    }
}

/// One update, then the model's export and whatever is due to be saved.
fn update(
    learner: &mut Learner,
    rollout: &Rollout,
    saving: &Saving,
    env_steps: u64,
    episodes: u64,
) -> Result<Updated, String> {
    let start = Instant::now();
    let stats = learner.update(rollout);
    let model = learner.net.export_onnx().map_err(|e| e.to_string())?;
    if saving.models_every > 0 && learner.updates % saving.models_every == 0 {
        save_model_snapshot(&saving.models, learner.updates, &model.bytes)?;
    }
    let due = learner.updates % saving.every.max(1) == 0
        || learner.updates >= learner.total_updates
        || env_steps >= saving.total_steps;
    let checkpoint = if due {
        let state = CheckpointState {
            updates: learner.updates,
            total_updates: learner.total_updates,
            adam_step: learner.adam.step,
            seed: learner.seed,
            env_steps,
            episodes,
            weights_version: learner.updates,
            model: learner.net.config().clone(),
            config: saving.config.clone(),
        };
        let dir = checkpoint::save(&saving.checkpoints, learner, &state, &model.bytes)
            .map_err(|e| e.to_string())?;
        checkpoint::prune(&saving.checkpoints, saving.keep);
        Some(dir)
    } else {
        None
    };
    Ok(Updated {
        stats,
        model: model.bytes,
        seconds: start.elapsed().as_secs_f64(),
        checkpoint,
    })
}

/// Writes `dir/update-NNNNNN.onnx` (via a temporary file and a rename, so
/// a crash never leaves half a model under the final name).
pub fn save_model_snapshot(dir: &Path, update: u64, onnx: &[u8]) -> Result<PathBuf, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let path = dir.join(format!("update-{update:06}.onnx"));
    let tmp = dir.join(format!(".update-{update:06}.onnx.tmp"));
    std::fs::write(&tmp, onnx)
        .and_then(|()| std::fs::rename(&tmp, &path))
        .map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}
