//! `cairn mission --secure` (issue 18): what a secured run turns on, in one place.
//!
//! Today: MQTT with TLS on every connection and one identity per node. The run provisions
//! the mission's identities into `<work>/pki` (`cairn-gcs provision`'s library,
//! [`cairn_gcs::provision`]): a mission CA, a certificate per drone (CN = `uav-i`) and for
//! the GCS (`gcs`), the broker's server certificate and its ACL. The broker is Debian's
//! mosquitto with TLS, `require_certificate`, `use_identity_as_username` and the ACL file
//! (rumqttd, the laptop demo's embedded broker, stays plaintext: it has no ACLs); every
//! agent gets `[gcs.tls]` and the GCS `[mqtt.tls]` with its own files.
//!
//! MAVLink 2 signing of every drone's flight-controller link: a new random key per drone in
//! `<work>/pki/mavlink/<drone>.key` (mode 0600), given to the simulator's vehicle
//! ([`SecureRun::sign_sim`]: `[signing] key_files`, one per vehicle) and to that drone's
//! agent ([`SecureRun::sign_agent`]: `[autopilot.signing] key_file`, the timestamp beside
//! it), so each link is signed with its own key and the simulator drops unsigned commands.

use std::path::Path;

use cairn_gcs::provision::{ProvisionOptions, Provisioned, provision};
use cairn_proto::mqtt_tls::MqttTlsConfig;
use cairn_proto::{DroneId, MissionId, NodeId};

/// What `--secure` turns on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Secure {
    /// MQTT: TLS with the mission CA, client certificates per node, broker ACLs.
    pub mqtt: bool,
    /// MAVLink 2 signing with a key per drone between each agent and its flight controller.
    pub mavlink: bool,
}

impl Default for Secure {
    /// Everything on.
    fn default() -> Self {
        Secure {
            mqtt: true,
            mavlink: true,
        }
    }
}

/// A provisioned run: where every node's files are.
#[derive(Debug, Clone)]
pub struct SecureRun {
    pub secure: Secure,
    /// The MQTT identities (`None` when `mqtt` is off).
    pub pki: Option<Provisioned>,
    /// Each drone's MAVLink signing key file, in drone order (`None` when `mavlink` is off).
    pub mavlink_keys: Option<Vec<std::path::PathBuf>>,
    /// The address the broker listens on and is reached by (in its certificate).
    pub broker_host: String,
}

impl Secure {
    /// Provisions the run's identities into `dir` (replacing an earlier run's), for a
    /// broker on `127.0.0.1`.
    pub fn provision(
        &self,
        mission: &MissionId,
        drones: &[DroneId],
        dir: &Path,
    ) -> anyhow::Result<SecureRun> {
        self.provision_at(mission, drones, dir, "127.0.0.1")
    }

    /// [`Secure::provision`] for a broker at `broker_host` (e.g. its network namespace's
    /// address).
    pub fn provision_at(
        &self,
        mission: &MissionId,
        drones: &[DroneId],
        dir: &Path,
        broker_host: &str,
    ) -> anyhow::Result<SecureRun> {
        let pki = if self.mqtt {
            let mut o = ProvisionOptions::new(mission.clone(), drones.len(), dir.to_path_buf())?;
            o.drones = drones.to_vec();
            if broker_host != "127.0.0.1" {
                o.broker_hosts.push(broker_host.to_owned());
            }
            o.force = true;
            o.valid_days = 2;
            Some(provision(&o)?)
        } else {
            None
        };
        let mavlink_keys = if self.mavlink {
            Some(mavlink_keys(drones, &dir.join("mavlink"))?)
        } else {
            None
        };
        Ok(SecureRun {
            secure: self.clone(),
            pki,
            mavlink_keys,
            broker_host: broker_host.to_owned(),
        })
    }
}

/// A new key per drone in `dir/<drone>.key` (0600; an earlier run's keys and timestamps are
/// replaced), as absolute paths: the simulator and the agents may run elsewhere.
fn mavlink_keys(drones: &[DroneId], dir: &Path) -> anyhow::Result<Vec<std::path::PathBuf>> {
    use anyhow::Context as _;
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| dir.display().to_string())?;
    }
    std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
    let dir = std::fs::canonicalize(dir).with_context(|| dir.display().to_string())?;
    drones
        .iter()
        .map(|d| {
            let path = dir.join(format!("{d}.key"));
            cairn_onboard::signing::generate_key_file(&path)?;
            Ok(path)
        })
        .collect()
}

impl SecureRun {
    /// With MAVLink signing on: each vehicle of `sc` gets its drone's key (vehicle i flies
    /// drone i).
    pub fn sign_sim(&self, sc: &mut cairn_sim::SimConfig) {
        if let Some(keys) = &self.mavlink_keys {
            sc.signing.key_files = keys.clone();
        }
    }

    /// With MAVLink signing on: drone `i`'s agent signs its link with that drone's key.
    pub fn sign_agent(&self, i: usize, cfg: &mut cairn_onboard::config::OnboardConfig) {
        if let Some(key) = self.mavlink_keys.as_ref().and_then(|k| k.get(i)) {
            cfg.autopilot.signing.key_file = Some(key.clone());
        }
    }

    /// A node's TLS files, when MQTT is secured.
    pub fn tls(&self, node: &NodeId) -> Option<MqttTlsConfig> {
        self.pki.as_ref().map(|p| p.tls(node))
    }

    /// The mosquitto listener on the broker host's `port`: TLS with client certificates and the
    /// ACL when MQTT is secured, else plain and anonymous (the laptop demo).
    pub fn mosquitto_listener(&self, port: u16) -> String {
        match &self.pki {
            Some(p) => format!(
                "# TLS, a client certificate of the mission CA required, its CN the user name\n\
                 # for the ACL. `user root`: run by root (CI), mosquitto would otherwise drop\n\
                 # to the `mosquitto` user, who cannot read the 0600 server key (ignored when\n\
                 # not run by root).\nuser root\n{}",
                p.mosquitto_listener(port, Some(&self.broker_host))
            ),
            None => format!(
                "listener {port} {}\nallow_anonymous true\n",
                self.broker_host
            ),
        }
    }

    /// The broker URL for the GCS.
    pub fn broker_url(&self, port: u16) -> String {
        let scheme = if self.pki.is_some() { "mqtts" } else { "mqtt" };
        format!("{scheme}://{}:{port}", self.broker_host)
    }

    /// Waits for the broker to answer a CONNECT (as the GCS when secured).
    pub fn wait_broker(&self, addr: std::net::SocketAddr, wait: std::time::Duration) -> bool {
        let gcs = self.tls(&NodeId::Gcs);
        cairn_gcs::broker::wait_ready_with(addr, wait, gcs.as_ref())
    }
}

/// A mosquitto of this run on a free loopback port, stopped when dropped (the one-process
/// `--secure` run and the MQTT security tests; `--processes` starts its own with hooks).
pub struct Mosquitto {
    child: std::process::Child,
    pub addr: std::net::SocketAddr,
    /// Its config and log, in the folder it was started in.
    pub conf: std::path::PathBuf,
    pub log: std::path::PathBuf,
}

impl SecureRun {
    /// Starts mosquitto with [`SecureRun::mosquitto_listener`] in `dir` and waits until it
    /// answers (as the GCS when secured).
    pub fn start_mosquitto(&self, dir: &Path) -> anyhow::Result<Mosquitto> {
        self.start_mosquitto_with(dir, "")
    }

    /// [`SecureRun::start_mosquitto`] with `extra` lines appended to its config (e.g.
    /// `log_type debug`, where mosquitto names each publication its ACL denies).
    pub fn start_mosquitto_with(&self, dir: &Path, extra: &str) -> anyhow::Result<Mosquitto> {
        use anyhow::Context as _;
        let bin = ["/usr/sbin/mosquitto", "/usr/bin/mosquitto"]
            .into_iter()
            .find(|p| Path::new(p).is_file())
            .context(
                "mosquitto not found (Debian: apt-get install mosquitto); --secure needs it",
            )?;
        std::fs::create_dir_all(dir).with_context(|| dir.display().to_string())?;
        let port = crate::free_port();
        let conf = dir.join("mosquitto.conf");
        let log = dir.join("mosquitto.log");
        std::fs::write(
            &conf,
            format!(
                "# Generated by cairn mission --secure.\n{}persistence false\nlog_dest stdout\nmax_packet_size {}\n{extra}",
                self.mosquitto_listener(port),
                cairn_proto::MAX_MESSAGE_BYTES + 1024
            ),
        )
        .with_context(|| conf.display().to_string())?;
        let out = std::fs::File::create(&log).with_context(|| log.display().to_string())?;
        let child = std::process::Command::new(bin)
            .arg("-c")
            .arg(&conf)
            .stdout(out.try_clone()?)
            .stderr(out)
            .spawn()
            .context("starting mosquitto")?;
        let m = Mosquitto {
            child,
            addr: std::net::SocketAddr::from(([127, 0, 0, 1], port)),
            conf,
            log,
        };
        if !self.wait_broker(m.addr, std::time::Duration::from_secs(10)) {
            anyhow::bail!(
                "mosquitto did not answer on {} (see {})",
                m.addr,
                m.log.display()
            );
        }
        Ok(m)
    }
}

impl Mosquitto {
    /// SIGTERM (its log is flushed), then SIGKILL after 3 s.
    pub fn stop(mut self) {
        self.terminate();
    }

    fn terminate(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        let _ = std::process::Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let end = std::time::Instant::now() + std::time::Duration::from_secs(3);
        while std::time::Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Mosquitto {
    fn drop(&mut self) {
        self.terminate();
    }
}
