//! What logging costs the control loop: the time a service spends in its
//! telemetry hooks per step (cloning the messages and queueing the jobs),
//! with telemetry off, streaming to an absent viewer, and saving to a file,
//! while a stand-in loop does the per-step work of a 2-env sim at 64×64.
//!
//!     cargo run --release -p mast-telemetry --example overhead [STEPS]
//!
//! Prints µs per step spent in the hooks, the loop's steps/s, the ratio to
//! telemetry off, and how many jobs were dropped because the logging
//! thread was behind (dropping is what keeps the loop's cost flat).

use mast_msgs::{
    ActionMsg, BehaviourInfo, CameraInfo, EpisodeRef, Header, Observation, PolarGoal, Pose,
    RewardTerms, Tensor,
};
use mast_telemetry::{entities, Sink, Telemetry, TelemetryConfig};
use std::time::{Duration, Instant};

fn observation(side: u32, step: u32) -> Observation {
    let px = (side * side) as usize;
    let rgb: Vec<u8> = (0..px * 3).map(|i| (i * 7 + step as usize) as u8).collect();
    let depth: Vec<f32> = (0..px).map(|i| (i % 97) as f32 / 10.0).collect();
    let sem: Vec<u8> = (0..px).map(|i| (i % 40) as u8).collect();
    Observation {
        header: Header::new("bench", 0, 0, step),
        episode: EpisodeRef {
            split: "train".into(),
            house: 0,
            index: 0,
        },
        rgb: Tensor::from_u8(vec![side, side, 3], rgb),
        depth: Tensor::from_f32(vec![side, side, 1], &depth),
        semantic: Tensor::from_u8(vec![side, side, 1], sem),
        camera: CameraInfo {
            width: side,
            height: side,
            fx: side as f32 / 2.0,
            fy: side as f32 / 2.0,
            cx: side as f32 / 2.0,
            cy: side as f32 / 2.0,
            mount_height: 1.25,
            max_depth: 10.0,
        },
        pose: Pose {
            position: [step as f32 * 0.01, 0.0, 0.0],
            yaw: 0.0,
        },
        goal: PolarGoal {
            distance: 1.0,
            angle: 0.0,
        },
        reward: RewardTerms::default(),
        collided: false,
        done: false,
        metrics: None,
    }
}

/// Stand-in for a step's own work (rendering 2 envs at 64×64 takes about
/// this long here, `mast-sim bench`).
fn work() {
    let until = Instant::now() + Duration::from_micros(1500);
    while Instant::now() < until {
        std::hint::spin_loop();
    }
}

fn run(name: &str, cfg: &TelemetryConfig, steps: u32, side: u32, base: Option<f64>) -> f64 {
    let tel = Telemetry::start("bench", "overhead", cfg).expect("telemetry starts");
    let obs: Vec<Observation> = (0..16).map(|s| observation(side, s)).collect();
    let mut hooks = Duration::ZERO;
    let start = Instant::now();
    for step in 0..steps {
        work();
        let t = Instant::now();
        let o = &obs[(step % 16) as usize];
        if tel.wants_env(0) {
            let images = tel.wants_images(&o.header);
            let mut o = o.clone();
            o.header.step = step;
            tel.log(move |l| entities::log_observation(l, &o, images));
            let a = ActionMsg {
                header: Header::new("bench", 0, 0, step),
                action: 1,
                behaviour: Some(BehaviourInfo {
                    weights_version: 0,
                    log_prob: -1.0,
                    value: 0.5,
                    recurrent_state: Tensor::empty_f32(),
                }),
            };
            tel.log(move |l| entities::log_action(l, &a, Some([0.1, 0.6, 0.2, 0.1])));
        }
        hooks += t.elapsed();
    }
    let total = start.elapsed().as_secs_f64();
    let rate = steps as f64 / total;
    let dropped = tel.dropped();
    drop(tel);
    let per = hooks.as_secs_f64() * 1e6 / steps as f64;
    match base {
        Some(b) => println!(
            "{name:<34} {per:>8.1} µs/step in hooks  {rate:>7.0} steps/s  {:>5.3}× off  {dropped} jobs dropped",
            b / rate
        ),
        None => println!(
            "{name:<34} {per:>8.1} µs/step in hooks  {rate:>7.0} steps/s  1.000× off  {dropped} jobs dropped"
        ),
    }
    rate
}

fn main() {
    let steps: u32 = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(2000);
    let dir = std::env::temp_dir().join("mast-telemetry-overhead");
    for side in [64u32, 128] {
        println!("{steps} steps, {side}×{side} images, one logged env:");
        let off = TelemetryConfig::default();
        let base = run("off", &off, steps, side, None);
        let absent = TelemetryConfig {
            sink: Sink::Connect,
            // Nothing listens here: the SDK keeps retrying in the background.
            url: "rerun+http://127.0.0.1:9/proxy".into(),
            ..TelemetryConfig::default()
        };
        run(
            "connect to an absent viewer",
            &absent,
            steps,
            side,
            Some(base),
        );
        let save = TelemetryConfig {
            sink: Sink::Save,
            save_dir: dir.clone(),
            ..TelemetryConfig::default()
        };
        run("save to .rrd", &save, steps, side, Some(base));
        let file = dir.join("bench.rrd");
        if let Ok(m) = std::fs::metadata(&file) {
            println!(
                "  .rrd: {:.1} MB for {steps} steps ({:.2} MB per 1000)",
                m.len() as f64 / 1e6,
                m.len() as f64 / 1e6 / steps as f64 * 1000.0
            );
        }
    }
}
