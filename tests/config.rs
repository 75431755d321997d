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
        assert!(
            out.status.success(),
            "{service}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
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
        let ok = print_config(
            service,
            &["--set", "mapper.radius=8", "--set", "ppo.epochs=3"],
        );
        assert!(
            ok.status.success(),
            "{service}: {}",
            String::from_utf8_lossy(&ok.stderr)
        );
        // ...a section nobody reads is not.
        let bad = print_config(service, &["--set", "mappr.radius=8"]);
        assert_eq!(
            bad.status.code(),
            Some(2),
            "{service} exits with the bad-config code"
        );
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
    assert!(
        !bad.status.success() && err.contains("did you mean `trainer`?"),
        "{err}"
    );
}

/// What a service prints with `print-config` (and `args` before it).
fn printed(service: &str, args: &[&str]) -> toml::Table {
    let out = print_config(service, args);
    assert!(
        out.status.success(),
        "{service}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    toml::from_str(&String::from_utf8_lossy(&out.stdout)).unwrap()
}

fn doc(name: &str) -> String {
    std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/").to_string() + name)
        .unwrap_or_else(|e| panic!("docs/{name}: {e}"))
}

/// A default as a docs table writes it: `64`, `2.5e-4`, `0.5 m`, `true`,
/// `` `learned` ``, `none` (no value).
fn doc_value(cell: &str) -> Option<toml::Value> {
    let cell = cell.trim().trim_matches('`');
    if cell == "none" {
        return None;
    }
    let number = cell.strip_suffix(" m").unwrap_or(cell);
    if let Ok(v) = number.parse::<f64>() {
        return Some(toml::Value::Float(v));
    }
    match cell {
        "true" => Some(toml::Value::Boolean(true)),
        "false" => Some(toml::Value::Boolean(false)),
        s => Some(toml::Value::String(s.to_string())),
    }
}

fn same(doc: &Option<toml::Value>, code: Option<&toml::Value>) -> bool {
    let num = |v: &toml::Value| match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(f) => Some(*f),
        _ => None,
    };
    match (doc, code) {
        (None, None) => true,
        (Some(d), Some(c)) => match (num(d), num(c)) {
            (Some(a), Some(b)) => (a - b).abs() <= 1e-12 * a.abs().max(b.abs()),
            _ => d == c,
        },
        _ => false,
    }
}

/// Checks each `| \`key\` | default … |` row of a docs table (the rows of
/// the table that follows `heading`) against the printed section; returns
/// how many rows it checked.
fn check_table(file: &str, heading: &str, column: usize, section: &toml::Table) -> usize {
    let text = doc(file);
    let start = text
        .find(heading)
        .unwrap_or_else(|| panic!("docs/{file}: no `{heading}`"));
    let (mut checked, mut listed) = (0, Vec::new());
    for line in text[start..].lines().skip_while(|l| !l.starts_with('|')) {
        if !line.starts_with('|') {
            break;
        }
        let cells: Vec<&str> = line.trim_matches('|').split('|').map(str::trim).collect();
        let Some(key) = cells[0].strip_prefix('`').and_then(|k| k.strip_suffix('`')) else {
            continue; // the header and its rule
        };
        let code = section.get(key);
        if code.is_some_and(toml::Value::is_table) {
            continue; // a subsection, documented below it
        }
        let want = doc_value(cells[column]);
        assert!(
            same(&want, code),
            "docs/{file} says `{key}` defaults to {:?}, print-config prints {code:?}",
            cells[column]
        );
        checked += 1;
        listed.push(key.to_string());
    }
    for (key, value) in section {
        assert!(
            value.is_table() || listed.contains(key),
            "docs/{file}: the table after `{heading}` does not list `{key}`"
        );
    }
    checked
}

/// The default tables of the docs say what the code does: each row's
/// default equals the service's `print-config`, so a default changed in
/// the code and not in the docs fails here.
#[test]
fn the_docs_default_tables_are_the_services_defaults() {
    let section = |t: &toml::Table, name: &str| t[name].as_table().unwrap().clone();
    let mapper = printed("mast-mapper", &[]);
    assert_eq!(
        check_table(
            "mapper.md",
            "## Settings (`[mapper]`)",
            1,
            &section(&mapper, "mapper")
        ),
        6
    );
    let policy = printed("mast-policy", &[]);
    assert_eq!(
        check_table(
            "policy.md",
            "## Settings (`[policy]`)",
            1,
            &section(&policy, "policy")
        ),
        11
    );
    let trainer = printed("mast-trainer", &[]);
    let paper = printed("mast-trainer", &["--set", "trainer.preset=\"paper\""]);
    let heading = "| key | default | paper preset | meaning |";
    assert_eq!(
        check_table("trainer.md", heading, 1, &section(&trainer, "ppo")),
        14
    );
    assert_eq!(
        check_table("trainer.md", heading, 2, &section(&paper, "ppo")),
        14
    );

    // docs/configuration.md lists the whole [sim] section as TOML.
    let text = doc("configuration.md");
    let block = text
        .split("## `[sim]` and its subsections")
        .nth(1)
        .and_then(|t| t.split("```toml\n").nth(1))
        .and_then(|t| t.split("```").next())
        .expect("the [sim] block of docs/configuration.md");
    let documented: toml::Table = toml::from_str(block).unwrap();
    let sim = printed("mast-sim", &[]);
    fn walk(path: &str, doc: &toml::Table, code: &toml::Table) -> usize {
        let mut n = 0;
        for (k, v) in code {
            let here = format!("{path}.{k}");
            match (v, doc.get(k)) {
                (toml::Value::Table(c), Some(toml::Value::Table(d))) => n += walk(&here, d, c),
                (v, d) => {
                    assert!(
                        same(&d.cloned(), Some(v)),
                        "docs/configuration.md has `{here}` = {d:?}, mast-sim print-config {v:?}"
                    );
                    n += 1;
                }
            }
        }
        for k in doc.keys() {
            assert!(
                code.contains_key(k),
                "docs/configuration.md lists `{path}.{k}`, which mast-sim does not have"
            );
        }
        n
    }
    assert!(
        walk(
            "sim",
            &documented["sim"].as_table().unwrap().clone(),
            &section(&sim, "sim")
        ) > 50
    );
}
