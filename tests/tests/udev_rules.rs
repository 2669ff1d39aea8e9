//! The udev rules (`udev/99-tandem-haptics.rules`): their syntax, read the way udev reads it
//! (comma-separated `KEY{attr}OP"value"` pairs, match keys compared with `==`/`!=`, assignment
//! keys set with `=`/`+=`/`-=`/`:=`), and the access policy (group `tandem`, mode 0660, never
//! world-writable; the Falcon gets `/dev/tandem-falcon`).
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::path::Path;

const RULES: &str = "../udev/99-tandem-haptics.rules";

/// Keys that match (compared) and keys that assign, as udev(7) lists them.
const MATCH_KEYS: &[&str] = &[
    "ACTION",
    "DEVPATH",
    "KERNEL",
    "KERNELS",
    "NAME",
    "SYMLINK",
    "SUBSYSTEM",
    "SUBSYSTEMS",
    "DRIVER",
    "DRIVERS",
    "ATTR",
    "ATTRS",
    "SYSCTL",
    "ENV",
    "CONST",
    "TAG",
    "TAGS",
    "TEST",
    "PROGRAM",
    "RESULT",
];
const ASSIGN_KEYS: &[&str] = &[
    "NAME", "SYMLINK", "OWNER", "GROUP", "MODE", "SECLABEL", "ATTR", "SYSCTL", "ENV", "TAG", "RUN",
    "LABEL", "GOTO", "IMPORT", "OPTIONS",
];

#[derive(Debug, PartialEq)]
struct Pair {
    key: String,
    attr: Option<String>,
    op: String,
    value: String,
}

/// One rule line into its pairs, or what is wrong with it.
fn parse_rule(line: &str) -> Result<Vec<Pair>, String> {
    let mut pairs = Vec::new();
    let mut rest = line.trim();
    while !rest.is_empty() {
        let key_len = rest
            .find(|c: char| !c.is_ascii_uppercase() && c != '_')
            .ok_or_else(|| format!("no operator after `{rest}`"))?;
        let key = &rest[..key_len];
        if key.is_empty() {
            return Err(format!("expected a key at `{rest}`"));
        }
        rest = &rest[key_len..];
        let mut attr = None;
        if let Some(after) = rest.strip_prefix('{') {
            let end = after.find('}').ok_or("unclosed `{`")?;
            attr = Some(after[..end].to_string());
            rest = &after[end + 1..];
        }
        let op = ["==", "!=", "+=", "-=", ":=", "="]
            .into_iter()
            .find(|op| rest.starts_with(op))
            .ok_or_else(|| format!("no operator after {key} at `{rest}`"))?;
        rest = &rest[op.len()..];
        let after = rest
            .strip_prefix('"')
            .ok_or_else(|| format!("{key}: value not quoted"))?;
        let end = after
            .find('"')
            .ok_or_else(|| format!("{key}: unclosed quote"))?;
        pairs.push(Pair {
            key: key.to_string(),
            attr,
            op: op.to_string(),
            value: after[..end].to_string(),
        });
        rest = after[end + 1..].trim_start();
        if let Some(next) = rest.strip_prefix(',') {
            rest = next.trim_start();
            if rest.is_empty() {
                return Err("trailing comma".to_string());
            }
        } else if !rest.is_empty() {
            return Err(format!("expected `,` before `{rest}`"));
        }
    }
    for p in &pairs {
        let matching = p.op == "==" || p.op == "!=";
        let known = if matching { MATCH_KEYS } else { ASSIGN_KEYS };
        if !known.contains(&p.key.as_str()) {
            return Err(format!("{} cannot be used with {}", p.key, p.op));
        }
        let needs_attr = matches!(p.key.as_str(), "ATTR" | "ATTRS" | "ENV" | "SYSCTL");
        if needs_attr != p.attr.is_some() {
            return Err(format!("{}: attribute braces wrong", p.key));
        }
    }
    if !pairs.iter().any(|p| p.op == "==" || p.op == "!=") {
        return Err("a rule without a match applies to every device".to_string());
    }
    Ok(pairs)
}

fn rules() -> Vec<(usize, Vec<Pair>)> {
    let text = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join(RULES)).unwrap();
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .map(|(n, l)| {
            let pairs = parse_rule(l).unwrap_or_else(|e| panic!("line {}: {e}: {l}", n + 1));
            (n + 1, pairs)
        })
        .collect()
}

#[test]
fn every_rule_parses() {
    assert!(rules().len() >= 4);
}

#[test]
fn access_is_group_tandem_mode_0660_never_world_writable() {
    for (line, pairs) in rules() {
        let get = |key: &str| pairs.iter().find(|p| p.key == key && p.op == "=");
        if let Some(mode) = get("MODE") {
            let bits = u32::from_str_radix(&mode.value, 8)
                .unwrap_or_else(|e| panic!("line {line}: MODE {}: {e}", mode.value));
            assert_eq!(bits & 0o002, 0, "line {line}: world-writable");
            assert_eq!(bits, 0o660, "line {line}: MODE {}", mode.value);
            let group = get("GROUP").unwrap_or_else(|| panic!("line {line}: MODE without GROUP"));
            assert_eq!(group.value, "tandem", "line {line}");
        }
        assert!(
            get("OWNER").is_none(),
            "line {line}: no OWNER, the group grants access"
        );
    }
}

#[test]
fn the_falcon_gets_its_stable_name() {
    let falcon_tty = rules()
        .into_iter()
        .map(|(_, p)| p)
        .find(|p| {
            p.iter().any(|x| x.key == "SUBSYSTEM" && x.value == "tty")
                && p.iter()
                    .any(|x| x.attr.as_deref() == Some("idProduct") && x.value == "cb48")
        })
        .expect("a tty rule for 0403:cb48");
    assert!(
        falcon_tty
            .iter()
            .any(|p| p.key == "SYMLINK" && p.op == "+=" && p.value == "tandem-falcon")
    );
    assert!(
        falcon_tty
            .iter()
            .any(|p| p.attr.as_deref() == Some("idVendor") && p.value == "0403")
    );
}

#[test]
fn the_parser_refuses_what_udev_refuses() {
    assert!(parse_rule(r#"SUBSYSTEM=="tty", MODE="0660""#).is_ok());
    assert!(
        parse_rule(r#"SUBSYSTEM=="tty" MODE="0660""#).is_err(),
        "missing comma"
    );
    assert!(
        parse_rule(r#"SUBSYSTEM=="tty", MODE=0660"#).is_err(),
        "unquoted"
    );
    assert!(
        parse_rule(r#"GROUP=="tandem""#).is_err(),
        "GROUP is not a match key"
    );
    assert!(
        parse_rule(r#"MODE="0660""#).is_err(),
        "matches every device"
    );
    assert!(
        parse_rule(r#"ATTR=="x", MODE="0660""#).is_err(),
        "ATTR needs braces"
    );
    assert!(
        parse_rule(r#"SUBSYSTEM=="tty","#).is_err(),
        "trailing comma"
    );
}

#[test]
#[allow(clippy::print_stderr)] // Says which checks ran.
fn udevadm_verify_accepts_the_rules_where_it_exists() {
    // `udevadm verify` arrived in systemd 254; older udev (Debian 12's 252) has no verifier,
    // and the checks above stand alone.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(RULES);
    let Ok(out) = std::process::Command::new("udevadm")
        .arg("verify")
        .arg(&path)
        .output()
    else {
        eprintln!("udevadm is not installed: only this file's own checks ran");
        return;
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    if stderr.contains("Unknown command") || stderr.contains("unknown command") {
        eprintln!("this udevadm has no `verify`: only this file's own checks ran");
        return;
    }
    assert!(out.status.success(), "udevadm verify: {stderr}");
}
