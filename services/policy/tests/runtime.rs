//! ONNX Runtime (through `ort`, the library found in `.venv`) runs every
//! variant's exported model: outputs are finite and of the right shapes, a
//! batch row equals the same sample run alone, and models with the wrong
//! interface or corrupt bytes are refused with a reason.

use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};
use mast_policy::runtime::{Batch, PolicySession, RuntimeError};

fn batch(cfg: &ModelConfig, n: usize, seed: u64) -> Batch {
    let mut s = seed;
    let mut rnd = move || {
        s = s
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((s >> 40) as f32) / (1u64 << 24) as f32
    };
    let px = (cfg.image_size * cfg.image_size) as usize;
    let h = cfg.hidden as usize;
    Batch {
        batch: n,
        rgbd: (0..n * 4 * px).map(|_| rnd()).collect(),
        map: cfg.map_channels().map(|c| {
            (0..n * (c * cfg.map_side * cfg.map_side) as usize)
                .map(|_| (rnd() < 0.2) as u8 as f32)
                .collect()
        }),
        goal: (0..n * 3).map(|_| rnd() * 2.0 - 1.0).collect(),
        prev_action: (0..n).map(|k| (k % 5) as i64).collect(),
        h0: (0..n * h).map(|_| rnd() - 0.5).collect(),
        not_done: (0..n).map(|k| (k % 2) as f32).collect(),
    }
}

fn row(b: &Batch, k: usize) -> Batch {
    let per = |v: &Vec<f32>| {
        let w = v.len() / b.batch;
        v[k * w..(k + 1) * w].to_vec()
    };
    Batch {
        batch: 1,
        rgbd: per(&b.rgbd),
        map: b.map.as_ref().map(per),
        goal: per(&b.goal),
        prev_action: vec![b.prev_action[k]],
        h0: per(&b.h0),
        not_done: vec![b.not_done[k]],
    }
}

#[test]
fn every_variant_runs_batched_like_single_samples() {
    for v in Variant::ALL {
        let cfg = ModelConfig::preset(v, Preset::Cpu);
        let model = export(&cfg, &mut SeededInit::new(11)).unwrap();
        let mut session = PolicySession::new(&model.bytes, 1).unwrap();
        assert_eq!(session.interface.image_size, cfg.image_size as usize);
        assert_eq!(session.interface.hidden, cfg.hidden as usize);
        assert_eq!(session.interface.attention, v.has_attention());
        let b = batch(&cfg, 3, 5);
        let out = session.run(&b).unwrap();
        assert_eq!(out.logits.len(), 12);
        assert_eq!(out.value.len(), 3);
        assert_eq!(out.h1.len(), 3 * cfg.hidden as usize);
        assert!(out
            .logits
            .iter()
            .chain(&out.value)
            .chain(&out.h1)
            .all(|x| x.is_finite()));
        for k in 0..3 {
            let one = session.run(&row(&b, k)).unwrap();
            for a in 0..4 {
                assert!(
                    (one.logits[a] - out.logits[k * 4 + a]).abs() < 1e-5,
                    "{v}: row {k}"
                );
            }
            assert!((one.value[0] - out.value[k]).abs() < 1e-5);
        }
        if let Some(att) = &out.attention {
            let t = (cfg.map_side * cfg.map_side) as usize;
            for r in att.chunks(t).take(50) {
                assert!((r.iter().sum::<f32>() - 1.0).abs() < 1e-4);
            }
        }
    }
}

#[test]
fn bad_models_and_batches_are_refused_with_a_reason() {
    let cfg = ModelConfig::preset(Variant::Mast, Preset::Cpu);
    let model = export(&cfg, &mut SeededInit::new(1)).unwrap();
    let truncated = &model.bytes[..model.bytes.len() / 2];
    assert!(matches!(
        PolicySession::new(truncated, 1),
        Err(RuntimeError::Model(_))
    ));
    assert!(matches!(
        PolicySession::new(b"not a model", 1),
        Err(RuntimeError::Model(_))
    ));
    let mut session = PolicySession::new(&model.bytes, 1).unwrap();
    let mut b = batch(&cfg, 2, 3);
    b.goal.pop();
    let err = session.run(&b).unwrap_err().to_string();
    assert!(err.contains("goal"), "{err}");
    let mut b = batch(&cfg, 2, 3);
    b.map = None;
    assert!(session.run(&b).unwrap_err().to_string().contains("map"));
}

/// Parity as the policy runs it: `ort` against the plain-Rust reference
/// forward pass, same weights and inputs, every variant (cpu preset).
#[test]
fn ort_matches_the_reference_forward_pass() {
    use mast_model::network::{param_specs, NamedWeights, ParamSource};
    use mast_model::reference::forward;
    for v in Variant::ALL {
        let cfg = ModelConfig::preset(v, Preset::Cpu);
        let mut init = SeededInit::new(21);
        let mut named = NamedWeights::default();
        for spec in param_specs(&cfg).unwrap() {
            let mut values = init.values(&spec).unwrap();
            // A larger actor so logits differ by more than rounding.
            if spec.name.starts_with("actor.") {
                values.iter_mut().for_each(|x| *x *= 100.0);
            }
            named
                .0
                .insert(spec.name.clone(), (spec.shape.clone(), values));
        }
        let model = export(&cfg, &mut named.clone()).unwrap();
        let mut session = PolicySession::new(&model.bytes, 1).unwrap();
        let b = batch(&cfg, 3, 9);
        let got = session.run(&b).unwrap();
        let want = forward(&cfg, &named, &b).unwrap();
        let max = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max)
        };
        assert_eq!(got.logits.len(), want.logits.len());
        let d = [
            max(&got.logits, &want.logits),
            max(&got.value, &want.value),
            max(&got.h1, &want.h1),
        ];
        assert!(
            d.iter().all(|&x| x < 1e-4),
            "{v}: logits/value/h1 differ by {d:?}"
        );
        if let (Some(a), Some(b)) = (&got.attention, &want.attention) {
            assert!(max(a, b) < 1e-4, "{v}: attention differs by {}", max(a, b));
        }
        assert_eq!(got.attention.is_some(), v.has_attention());
    }
}
