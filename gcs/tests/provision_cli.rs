//! `cairn-gcs provision` as an operator runs it: the files it writes, a second run refused
//! without `--force`, bad arguments named, and the GCS snippet accepted by `serve`'s config
//! loading (a bad TLS file named at start).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_cairn-gcs"))
}

#[test]
fn provision_writes_every_nodes_identity_and_refuses_to_overwrite_without_force() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("pki");
    let run = |extra: &[&str]| {
        bin()
            .args([
                "provision",
                "--mission",
                "bear-lake",
                "--drones",
                "2",
                "--out",
            ])
            .arg(&out)
            .args(["--broker-host", "10.1.2.3"])
            .args(extra)
            .output()
            .unwrap()
    };
    let o = run(&[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("mosquitto -c"), "{stdout}");
    for f in [
        "ca.pem",
        "ca.key",
        "broker/server.pem",
        "broker/server.key",
        "broker/mosquitto.conf",
        "broker/acl",
        "gcs/gcs.pem",
        "gcs/gcs.key",
        "gcs/mqtt.toml",
        "uav-1/uav-1.pem",
        "uav-2/uav-2.key",
        "uav-2/onboard-gcs.toml",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    assert!(!out.join("uav-3").exists());
    let snippet = std::fs::read_to_string(out.join("uav-1/onboard-gcs.toml")).unwrap();
    assert!(snippet.contains("host = \"10.1.2.3\""), "{snippet}");

    let key = std::fs::read(out.join("uav-1/uav-1.key")).unwrap();
    let o = run(&[]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("already holds keys") && err.contains("--force"),
        "{err}"
    );
    assert_eq!(std::fs::read(out.join("uav-1/uav-1.key")).unwrap(), key);
    let o = run(&["--force"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_ne!(std::fs::read(out.join("uav-1/uav-1.key")).unwrap(), key);

    // The GCS's snippet is a valid `--config`; with its certificate gone, the error names
    // the field and the file before anything starts.
    let o = bin()
        .arg("--config")
        .arg(out.join("gcs/mqtt.toml"))
        .arg("default-config")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::remove_file(out.join("gcs/gcs.pem")).unwrap();
    let o = bin()
        .arg("--config")
        .arg(out.join("gcs/mqtt.toml"))
        .arg("default-config")
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("mqtt.tls.cert_file") && err.contains("gcs/gcs.pem"),
        "{err}"
    );
}

#[test]
fn bad_provision_arguments_are_named() {
    let dir = tempfile::tempdir().unwrap();
    for (args, want) in [
        (vec!["--mission", "Bear Lake", "--drones", "2"], "--mission"),
        (vec!["--mission", "m", "--drones", "0"], "--drones 0"),
        (
            vec!["--mission", "m", "--drones", "2", "--valid-days", "0"],
            "--valid-days",
        ),
    ] {
        let o = bin()
            .arg("provision")
            .args(&args)
            .arg("--out")
            .arg(dir.path().join("x"))
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
}
