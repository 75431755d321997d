//! Prints parameters, FLOPs per step and ONNX size of every variant in both
//! presets: `cargo run --release -p mast-model --example sizes`.

use mast_model::{export, ModelConfig, Preset, SeededInit, Variant};

fn main() {
    println!("| variant | preset | parameters | MFLOP per step | ONNX bytes |");
    println!("| --- | --- | --- | --- | --- |");
    for preset in [Preset::Cpu, Preset::Paper] {
        for v in Variant::ALL {
            let cfg = ModelConfig::preset(v, preset);
            let m = export(&cfg, &mut SeededInit::new(0)).expect("presets export");
            println!(
                "| {} | {:?} | {} | {:.1} | {} |",
                v,
                preset,
                m.parameter_count(),
                cfg.flops() as f64 / 1e6,
                m.bytes.len()
            );
        }
    }
}
