//! `tandem kin`, run as an integrator runs it to check a robot's calibration.
#![allow(
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic,
    clippy::indexing_slicing
)]

use std::process::{Command, Output};

use serde_json::Value;

fn tandem(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(args)
        .output()
        .expect("run tandem")
}

fn json(args: &[&str]) -> Value {
    let out = tandem(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

fn matrix(v: &Value) -> Vec<Vec<f64>> {
    v.as_array().unwrap().iter().map(numbers).collect()
}

const Q: &str = "0.4,-0.3,0.7,0.2,0.5,-0.3,-1.2,0.4,0.8,-0.6";
const ARM_Q: &str = "0.2,0.5,-0.3,-1.2,0.4,0.8,-0.6";

#[test]
fn arm_only_zero_configuration_is_upright_at_1_1785_m() {
    let v = json(&["kin", "fk", "--arm-only", "--q", "0,0,0,0,0,0,0"]);
    let p = numbers(&v["tcp"]["position"]);
    assert!(p[0].abs() < 1e-12 && p[1].abs() < 1e-12);
    assert!((p[2] - 1.1785).abs() < 1e-12, "{p:?}");
    let r = matrix(&v["tcp"]["rotation"]);
    for (i, row) in r.iter().enumerate() {
        for (j, x) in row.iter().enumerate() {
            assert!((x - f64::from(u8::from(i == j))).abs() < 1e-12);
        }
    }
    assert_eq!(v["frame"], "arm base");
    assert!(v["mount"].is_null());
}

#[test]
fn whole_body_puts_the_arm_on_the_mount_on_the_base() {
    let v = json(&[
        "kin",
        "fk",
        "--q",
        "1,2,0,0,0,0,0,0,0,0",
        "--mount",
        "0.1,0,0.5,0,0,0",
    ]);
    let p = numbers(&v["tcp"]["position"]);
    assert!((p[0] - 1.1).abs() < 1e-12 && (p[1] - 2.0).abs() < 1e-12);
    assert!((p[2] - (0.5 + 1.1785)).abs() < 1e-12, "{p:?}");
    // A tool 0.1 m along the flange's Z adds 0.1 m straight up at zero.
    let v = json(&[
        "kin",
        "fk",
        "--q",
        "1,2,0,0,0,0,0,0,0,0",
        "--tool",
        "0,0,0.1,0,0,0",
    ]);
    let p = numbers(&v["tcp"]["position"]);
    assert!((p[2] - (0.55 + 1.1785 + 0.1)).abs() < 1e-12, "{p:?}");
}

#[test]
fn degrees_and_radians_agree() {
    let rad = json(&[
        "kin",
        "fk",
        "--q",
        "0,0,0.5235987755982988,0,0.5,0,-1,0,0.5,0",
    ]);
    let deg = json(&[
        "kin",
        "fk",
        "--degrees",
        "--q",
        "0,0,30,0,28.64788975654116,0,-57.29577951308232,0,28.64788975654116,0",
    ]);
    let a = numbers(&rad["tcp"]["position"]);
    let b = numbers(&deg["tcp"]["position"]);
    for (x, y) in a.iter().zip(&b) {
        assert!((x - y).abs() < 1e-9, "{a:?} {b:?}");
    }
}

#[test]
fn the_jacobian_is_6_by_n_and_matches_finite_differences_of_fk() {
    let v = json(&["kin", "jac", "--q", Q]);
    let j = matrix(&v["jacobian"]);
    assert_eq!(j.len(), 6);
    assert!(j.iter().all(|row| row.len() == 10));
    let q: Vec<f64> = Q.split(',').map(|x| x.parse().unwrap()).collect();
    let h = 1e-6;
    for (col, _) in q.iter().enumerate() {
        let mut plus = q.clone();
        let mut minus = q.clone();
        plus[col] += h;
        minus[col] -= h;
        let fmt = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:.17}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        let pp = numbers(&json(&["kin", "fk", "--compact", "--q", &fmt(&plus)])["tcp"]["position"]);
        let pm =
            numbers(&json(&["kin", "fk", "--compact", "--q", &fmt(&minus)])["tcp"]["position"]);
        for row in 0..3 {
            let fd = (pp[row] - pm[row]) / (2.0 * h);
            assert!(
                (fd - j[row][col]).abs() < 1e-6,
                "J[{row}][{col}] {} vs {fd}",
                j[row][col]
            );
        }
    }
    let v = json(&["kin", "jac", "--arm-only", "--q", ARM_Q]);
    let j = matrix(&v["jacobian"]);
    assert_eq!(j.len(), 6);
    assert!(j.iter().all(|row| row.len() == 7));
}

#[test]
fn ik_returns_joint_rates_that_produce_the_twist() {
    let twist = [0.05, -0.02, 0.03, 0.0, 0.1, -0.05];
    let t = twist.map(|x| x.to_string()).join(",");
    for extra in [&[][..], &["--damping", "0.001"][..]] {
        let mut args = vec!["kin", "ik", "--q", Q, "--twist", &t];
        args.extend_from_slice(extra);
        let v = json(&args);
        let qdot = numbers(&v["qdot"]);
        assert_eq!(qdot.len(), 10);
        assert_eq!(v["rank"], 6);
        assert_eq!(v["velocity_scale"], 1.0);
        let j = matrix(&json(&["kin", "jac", "--q", Q])["jacobian"]);
        for (row, want) in j.iter().zip(twist) {
            let got: f64 = row.iter().zip(&qdot).map(|(a, b)| a * b).sum();
            assert!((got - want).abs() < 1e-4, "{extra:?}: {got} vs {want}");
        }
    }
    let v = json(&["kin", "ik", "--arm-only", "--q", ARM_Q, "--twist", &t]);
    assert_eq!(numbers(&v["qdot"]).len(), 7);
}

#[test]
fn a_fast_twist_is_scaled_into_the_joint_velocity_limits() {
    let v = json(&[
        "kin",
        "ik",
        "--arm-only",
        "--q",
        ARM_Q,
        "--twist",
        "0,0,0,0,0,50",
    ]);
    let scale = v["velocity_scale"].as_f64().unwrap();
    assert!(scale < 1.0, "{scale}");
    let limits = tandem_hal::LWR4_LIMITS.max_velocity;
    for (qd, max) in numbers(&v["qdot"]).iter().zip(limits) {
        assert!(qd.abs() <= max * (1.0 + 1e-9), "{qd} > {max}");
    }
}

#[test]
fn bad_input_names_the_flag() {
    for (args, expect) in [
        (
            &["kin", "fk", "--q", "1,2"][..],
            "`--q` takes 10 comma-separated numbers",
        ),
        (
            &["kin", "fk", "--arm-only", "--q", "1,2,3,4,5,6,7,8"][..],
            "`--q` takes 7",
        ),
        (
            &["kin", "fk", "--q", "1,2,x,0,0,0,0,0,0,0"][..],
            "`--q`: `x` is not a finite number",
        ),
        (
            &["kin", "fk", "--q", "0,0,0,0,0,0,0,0,0,0", "--mount", "0,0"][..],
            "`--mount` takes 6",
        ),
        (
            &["kin", "ik", "--q", Q, "--twist", "1,2,3"][..],
            "`--twist` takes 6",
        ),
        (
            &[
                "kin",
                "ik",
                "--q",
                Q,
                "--twist",
                "0,0,0,0,0,0",
                "--damping",
                "-1",
            ][..],
            "damping",
        ),
    ] {
        let out = tandem(args);
        assert!(!out.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(expect), "{args:?}: {err}");
    }
}

#[test]
fn the_mount_and_tool_come_from_the_configuration_file() {
    let dir = std::env::temp_dir().join(format!("tandem-kin-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("rig.toml");
    std::fs::write(
        &file,
        "[controller.body.mount]\ntranslation = [0.2, 0.0, 0.7]\n[controller.body.tool]\ntranslation = [0.0, 0.0, 0.05]\n",
    )
    .unwrap();
    let v = json(&[
        "kin",
        "fk",
        "--config",
        file.to_str().unwrap(),
        "--q",
        "0,0,0,0,0,0,0,0,0,0",
    ]);
    let p = numbers(&v["tcp"]["position"]);
    assert!(
        (p[0] - 0.2).abs() < 1e-12 && (p[2] - (0.7 + 1.1785 + 0.05)).abs() < 1e-12,
        "{p:?}"
    );
    std::fs::write(&file, "[controller.body.mount]\ntranslation = [0.2, 0.0]\n").unwrap();
    let out = tandem(&[
        "kin",
        "fk",
        "--config",
        file.to_str().unwrap(),
        "--q",
        "0,0,0,0,0,0,0,0,0,0",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("controller.body.mount.translation"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}
