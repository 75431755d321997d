//! The one configuration file: every service reads its own sections of it
//! and accepts the others' (`mast_bus::config::SECTIONS`), and a section no
//! service reads is refused by each of them with the closest known name.

mod common;

use common::binary;
use std::process::Command;

const SERVICES: [&str; 4] = ["mast-sim", "mast-mapper", "mast-policy", "mast-trainer"];

fn print_config(service: &str, args: &[&str]) -> std::process::Output {
    Command::new(binary(service))
        .args(args)
        .arg("print-config")
        .output()
        .unwrap_or_else(|e| panic!("{service}: {e}"))
}

#[test]
fn every_services_sections_are_known_to_the_others() {
    for service in SERVICES {
        let out = print_config(service, &[]);
        assert!(out.status.success(), "{service}: {}", String::from_utf8_lossy(&out.stderr));
        let printed: toml::Table = toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap();
        for key in printed.keys() {
            assert!(
                mast_bus::config::SECTIONS.contains(&key.as_str()),
                "{service} reads `{key}`, which mast_bus::config::SECTIONS does not list: the others would refuse it"
            );
        }
    }
}

#[test]
fn a_misspelt_section_stops_every_service_and_names_the_right_one() {
    for service in SERVICES {
        // Another service's section is fine...
        let ok = print_config(service, &["--set", "mapper.radius=8", "--set", "ppo.epochs=3"]);
        assert!(ok.status.success(), "{service}: {}", String::from_utf8_lossy(&ok.stderr));
        // ...a section nobody reads is not.
        let bad = print_config(service, &["--set", "mappr.radius=8"]);
        assert_eq!(bad.status.code(), Some(2), "{service} exits with the bad-config code");
        let err = String::from_utf8_lossy(&bad.stderr);
        assert!(
            err.contains("unknown section `mappr`") && err.contains("did you mean `mapper`?"),
            "{service}: {err}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.toml");
    std::fs::write(&file, "[sim]\nnum_envs = 2\n\n[trainr]\nenvs = 2\n").unwrap();
    let bad = print_config("mast-sim", &["--config", file.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(!bad.status.success() && err.contains("did you mean `trainer`?"), "{err}");
}
