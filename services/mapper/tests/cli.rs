//! `mast-mapper` as a user runs it: its configuration and its errors.

use std::process::Command;

fn mapper(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_mast-mapper"))
        .args(args)
        .output()
        .expect("mast-mapper runs")
}

#[test]
fn print_config_shows_the_mapper_section() {
    let o = mapper(&["--set", "mapper.radius=12", "print-config"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8(o.stdout).unwrap();
    assert!(
        text.contains("[mapper]") && text.contains("radius = 12"),
        "{text}"
    );
    assert!(text.contains("cell_size = 0.5"), "{text}");
}

#[test]
fn bad_config_stops_start_up_naming_the_key() {
    let o = mapper(&["--set", "mapper.radios=3", "print-config"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("radios"));
    let o = mapper(&["--set", "mapper.radius=0", "print-config"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("mapper.radius"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
