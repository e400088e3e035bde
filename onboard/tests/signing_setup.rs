//! `cairn-onboard signing setup` against `cairn-sim` over a real socket: SETUP_SIGNING gives
//! the flight controller the key, the command waits for a HEARTBEAT signed with it, and
//! from then on the simulator drops unsigned commands.
#![cfg(not(target_arch = "aarch64"))] // cairn-sim is a host-only dev-dependency

use cairn_sim::config::Flavour;
use cairn_sim::{SimConfig, runner};
use std::process::Command;

#[test]
fn signing_setup_generates_a_private_key_and_the_flight_controller_signs_with_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let key_file = dir.path().join("uav-1.key");
    let mut cfg = SimConfig {
        vehicles: 1,
        flavour: Flavour::Px4,
        ..SimConfig::default()
    };
    cfg.ports.port_offset = 4720;
    cfg.ports.px4_gcs_link = false;
    let sim = runner::spawn(cfg).expect("sim starts");
    let remote = sim.endpoints()[0].udp_remote.expect("PX4 remote");
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
        .args(["signing", "setup", "--generate", "--timeout-s", "10"])
        .arg("--key-file")
        .arg(&key_file)
        .arg("--fc")
        .arg(format!("udpin:{remote}"))
        .output()
        .expect("run cairn-onboard");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("signing set up: system 1 signs with the key"),
        "{stdout}"
    );
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(&key_file)
            .expect("key file")
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, 0o600);
    }
    assert!(sim.with_swarm(|s| s.vehicle(0).is_some_and(|v| v.signing())));
    // Running it again without --generate over the now-signed link: the flight controller
    // no longer takes an unsigned SETUP_SIGNING, and says nothing signed with another key.
    let other = dir.path().join("other.key");
    cairn_onboard::signing::generate_key_file(&other).expect("key");
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
        .args(["signing", "setup", "--timeout-s", "1.5"])
        .arg("--key-file")
        .arg(&other)
        .arg("--fc")
        .arg(format!("udpin:{remote}"))
        .output()
        .expect("run cairn-onboard");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("took no key"), "{stderr}");
    // --generate never overwrites a key.
    let out = Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
        .args([
            "signing",
            "setup",
            "--generate",
            "--fc",
            "udpin:127.0.0.1:1",
        ])
        .arg("--key-file")
        .arg(&key_file)
        .output()
        .expect("run cairn-onboard");
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("uav-1.key"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    sim.shutdown();
}

#[test]
fn check_config_checks_the_signing_key_file_as_the_agent_will() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().expect("tempdir");
    let key = dir.path().join("fc.key");
    cairn_onboard::signing::generate_key_file(&key).expect("key");
    let example =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/onboard.example.toml"))
            .expect("example");
    let with_signing = example.replacen(
        "\n[gcs]\n",
        &format!(
            "\n[autopilot.signing]\nkey_file = \"{}\"\n\n[gcs]\n",
            key.display()
        ),
        1,
    );
    assert_ne!(with_signing, example);
    let cfg = dir.path().join("onboard.toml");
    std::fs::write(&cfg, with_signing).expect("write");
    let check = || {
        Command::new(env!("CARGO_BIN_EXE_cairn-onboard"))
            .arg("--config")
            .arg(&cfg)
            .arg("check-config")
            .output()
            .expect("run cairn-onboard")
    };
    let out = check();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        String::from_utf8_lossy(&out.stdout).contains("signed with"),
        "{}",
        String::from_utf8_lossy(&out.stdout)
    );
    std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o644)).expect("chmod");
    let out = check();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("fc.key") && stderr.contains("mode 0644") && stderr.contains("chmod 600"),
        "{stderr}"
    );
}
