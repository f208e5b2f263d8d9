//! Issue 11 item 2: mutated daemon config files never panic the loader and are refused naming a field.
//!
//! [`IN_PROCESS`] mutations of the shipped `config/rovctl.toml` go through the daemon's loader (parse +
//! validate, as `rovctl check-config` does) in-process, for speed; [`THROUGH_BINARY`] more go through
//! `rovctl check-config FILE` itself, which must exit 0 (accepted) or 2 (refused, the field on
//! stderr), never 101 (a panic). Mutations: a value replaced by an out-of-range, non-finite, huge,
//! negative or wrongly typed one; a line deleted, duplicated, truncated or with its key renamed; random
//! bytes; a truncated file. Seeded and bounded.

mod daemon_support;

use std::path::Path;
use std::process::Command;

use rand::rngs::SmallRng;
use rand::{Rng, SeedableRng};
use rovctl::config::daemon::{resolve, Overrides, RawDaemonFile};
use rovctl::config::{ConfigError, Document, Origin};

const IN_PROCESS: usize = 10_000;
const THROUGH_BINARY: usize = 300;

const VALUES: &[&str] = &[
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "-1",
    "0",
    "0.0",
    "99999999999",
    "-9223372036854775808",
    "\"\"",
    "\"text\"",
    "true",
    "[]",
    "[1.0, 2.0]",
    "{}",
    "1e-300",
    "\"udpin:999.1.1.1:99999\"",
    "\"builtin:nothing.toml\"",
    "'\\u0000'",
];

/// A mutation and, when it replaced a value, the `section.key` it touched.
struct Mutated {
    text: String,
    key: Option<String>,
}

/// `section.key` of every `key = value` line, with its line index.
fn keyed_lines(text: &str) -> Vec<(usize, String)> {
    let mut section = String::new();
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let t = line.trim();
        if t.starts_with('[') {
            section = t.trim_matches(|c| c == '[' || c == ']').to_owned();
        } else if let Some((k, _)) = t.split_once('=').filter(|_| !t.starts_with('#')) {
            out.push((i, format!("{section}.{}", k.trim())));
        }
    }
    out
}

fn mutate(base: &str, keyed: &[(usize, String)], rng: &mut SmallRng) -> Mutated {
    let mut lines: Vec<String> = base.lines().map(str::to_owned).collect();
    let (i, key) = &keyed[rng.random_range(0..keyed.len())];
    let (i, key) = (*i, key.clone());
    let name = key.rsplit('.').next().unwrap_or("").to_owned();
    match rng.random_range(0..10) {
        0..=4 => {
            let v = VALUES[rng.random_range(0..VALUES.len())];
            lines[i] = format!("{name} = {v}");
            return Mutated {
                text: lines.join("\n"),
                key: Some(key),
            };
        }
        5 => {
            lines.remove(i);
        }
        6 => {
            let l = lines[i].clone();
            lines.insert(i, l);
        }
        7 => {
            let l = &lines[i];
            let cut = rng.random_range(0..l.len().max(1));
            lines[i] = l.chars().take(cut).collect();
        }
        8 => lines[i] = lines[i].replacen(&name, &format!("{name}x"), 1),
        _ => {
            let mut bytes = lines.join("\n").into_bytes();
            for _ in 0..rng.random_range(1..8) {
                let at = rng.random_range(0..bytes.len());
                bytes[at] = rng.random();
            }
            let cut = rng.random_range(bytes.len() / 2..=bytes.len());
            bytes.truncate(cut);
            return Mutated {
                text: String::from_utf8_lossy(&bytes).into_owned(),
                key: None,
            };
        }
    }
    Mutated {
        text: lines.join("\n"),
        key: None,
    }
}

fn load(text: &str) -> Result<(), ConfigError> {
    let doc = Document {
        origin: Origin::Builtin("fuzz.toml"),
        text: text.to_owned(),
    };
    let raw = RawDaemonFile::parse(&doc)?;
    resolve(raw, &doc.origin, Path::new(""), &Overrides::default()).map(|_| ())
}

/// A refusal names a field: a TOML position (`line N`) or a dotted field of the file.
fn names_a_field(e: &ConfigError, fields: &[String]) -> bool {
    e.field.starts_with("line ")
        || fields
            .iter()
            .any(|f| e.field == *f || e.field.starts_with(f.as_str()))
        || fields
            .iter()
            .any(|f| f.starts_with(&format!("{}.", e.field)))
}

#[test]
fn ten_thousand_mutated_configs_in_process() {
    let base = rovctl::config::builtin::get("rovctl.toml").unwrap();
    let keyed = keyed_lines(base);
    let fields: Vec<String> = keyed.iter().map(|(_, k)| k.clone()).collect();
    assert!(fields.len() > 40, "{} fields", fields.len());
    assert!(load(base).is_ok());
    let mut rng = SmallRng::seed_from_u64(2026);
    let (mut refused, mut accepted, mut out_of_range) = (0, 0, 0);
    let started = std::time::Instant::now();
    for _ in 0..IN_PROCESS {
        let m = mutate(base, &keyed, &mut rng);
        let outcome = std::panic::catch_unwind(|| load(&m.text));
        let Ok(result) = outcome else {
            panic!("the loader panicked on:\n{}", m.text);
        };
        match result {
            Ok(()) => accepted += 1,
            Err(e) => {
                refused += 1;
                assert!(
                    names_a_field(&e, &fields),
                    "refusal names no field: {e:?}\n{}",
                    m.text
                );
                // A replaced number out of its range is refused naming that very field.
                if let Some(key) = &m.key {
                    if e.field == *key {
                        out_of_range += 1;
                    }
                }
            }
        }
    }
    eprintln!(
        "{IN_PROCESS} mutated configs in {:.1} s: {refused} refused (naming a field; {out_of_range} \
         naming the mutated one), {accepted} accepted",
        started.elapsed().as_secs_f64()
    );
    assert!(refused > IN_PROCESS / 2 && out_of_range > IN_PROCESS / 10);
}

#[test]
fn three_hundred_mutated_configs_through_check_config() {
    let base = rovctl::config::builtin::get("rovctl.toml").unwrap();
    let keyed = keyed_lines(base);
    let dir = daemon_support::scratch("fuzz-config");
    let path = dir.join("rovctl.toml");
    let mut rng = SmallRng::seed_from_u64(7);
    let (mut refused, mut accepted) = (0, 0);
    for _ in 0..THROUGH_BINARY {
        let m = mutate(base, &keyed, &mut rng);
        std::fs::write(&path, &m.text).unwrap();
        let out = Command::new(daemon_support::bin())
            .arg("check-config")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        match out.status.code() {
            Some(0) => accepted += 1,
            Some(2) => {
                refused += 1;
                // The in-process check said which field; the binary says it too.
                if let Err(e) = load(&m.text) {
                    assert!(stderr.contains(&e.field), "{stderr}\n{}", m.text);
                }
            }
            other => panic!("check-config exit {other:?}: {stderr}\n{}", m.text),
        }
    }
    eprintln!("{THROUGH_BINARY} mutated configs through rovctl check-config: {refused} exit 2, {accepted} exit 0");
    assert!(refused > THROUGH_BINARY / 2);
    daemon_support::cleanup(&dir);
}
