//! `cairn-gcs provision`: the mission's MQTT identities (issue 18).
//!
//! One run makes, in the output folder:
//!
//! ```text
//! DIR/
//!   ca.pem, ca.key         the mission CA (ECDSA P-256); keep ca.key offline, it only
//!                          signs nodes added later
//!   broker/                the broker's: ca.pem, server.pem + server.key (SANs 127.0.0.1,
//!                          localhost and every --broker-host), mosquitto.conf, acl
//!   gcs/                   the GCS's: ca.pem, gcs.pem + gcs.key (CN gcs), mqtt.toml
//!   uav-1/ ... uav-N/      each drone's: ca.pem, uav-i.pem + uav-i.key (CN uav-i),
//!                          onboard-gcs.toml
//! ```
//!
//! Every node folder holds what that node needs (copy it to the Jetson); the config
//! snippets (`[mqtt]` + `[mqtt.tls]` for `cairn-gcs`, `[gcs]` + `[gcs.tls]` for
//! `cairn-onboard`) name its files. The broker's ACL ([`acl`]) lets a drone publish only
//! under its own node (`cairn/v1/<mission>/<drone>/<channel>`, drone channels only) and
//! read only its own command topics and the GCS's broadcasts; only the GCS publishes tasks,
//! commands, decisions, acks and the briefing. Mosquitto takes the certificate's common name
//! as the user name (`use_identity_as_username`), so the identity is the node id of the
//! topics. Keys are written 0600; a folder that already holds keys is refused unless
//! `force`.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use cairn_proto::mqtt_tls::MqttTlsConfig;
use cairn_proto::topics::{self, Channel, ROOT};
use cairn_proto::{DroneId, MissionId, NodeId};
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};

/// The channels a drone publishes on (under its own node).
pub const DRONE_PUBLISHES: [Channel; 6] = [
    Channel::Telemetry,
    Channel::Clues,
    Channel::TaskStatus,
    Channel::Presence,
    Channel::ApprovalRequests,
    Channel::Alerts,
];

/// The channels only the GCS publishes on, under each drone's node.
pub const GCS_TO_DRONE: [Channel; 5] = [
    Channel::Tasks,
    Channel::Commands,
    Channel::Decisions,
    Channel::Acks,
    Channel::Briefing,
];

/// The GCS's broadcasts a drone reads, under the `gcs` node (the GCS writes anything under
/// its own node: approval requests for operator tools too).
pub const GCS_BROADCASTS: [Channel; 3] = [Channel::Belief, Channel::Alerts, Channel::Briefing];

/// What to provision.
#[derive(Debug, Clone)]
pub struct ProvisionOptions {
    pub mission: MissionId,
    /// The drones, `uav-1..uav-N` for `--drones N`.
    pub drones: Vec<DroneId>,
    pub out: PathBuf,
    /// Names (DNS or IP) the broker is reached by, besides `127.0.0.1` and `localhost`.
    pub broker_hosts: Vec<String>,
    /// The broker's TLS port in the generated `mosquitto.conf` and the snippets.
    pub broker_port: u16,
    /// The host the snippets connect to (default: the first `broker_hosts`, else 127.0.0.1).
    pub connect_host: Option<String>,
    /// Validity of every certificate, days from now.
    pub valid_days: u32,
    /// Replace keys already in `out`.
    pub force: bool,
}

impl ProvisionOptions {
    /// `uav-1..uav-n` on `mission`, broker on 127.0.0.1:8883, one year.
    pub fn new(mission: MissionId, n: usize, out: PathBuf) -> Result<Self, ProvisionError> {
        if !(1..=64).contains(&n) {
            return Err(ProvisionError::Invalid(format!(
                "--drones {n}: must be in 1..=64"
            )));
        }
        let drones = (1..=n)
            .map(|i| DroneId::new(format!("uav-{i}")))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| ProvisionError::Invalid(e.to_string()))?;
        Ok(ProvisionOptions {
            mission,
            drones,
            out,
            broker_hosts: Vec::new(),
            broker_port: 8883,
            connect_host: None,
            valid_days: 365,
            force: false,
        })
    }
}

/// Why provisioning failed.
#[derive(Debug, thiserror::Error)]
pub enum ProvisionError {
    #[error("{0}")]
    Invalid(String),
    #[error(
        "{0} already holds keys (a provisioned mission); pass --force to replace them, or use another --out"
    )]
    Exists(PathBuf),
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("certificate for {node}: {source}")]
    Cert { node: String, source: rcgen::Error },
}

/// What was written, and the paths every user of it needs.
#[derive(Debug, Clone)]
pub struct Provisioned {
    /// The output folder, absolute.
    pub dir: PathBuf,
    pub mission: MissionId,
    pub drones: Vec<DroneId>,
}

impl Provisioned {
    /// The folder of a node's files (`gcs/`, `uav-3/`).
    pub fn node_dir(&self, node: &NodeId) -> PathBuf {
        self.dir.join(node.to_string())
    }

    /// A node's TLS files.
    pub fn tls(&self, node: &NodeId) -> MqttTlsConfig {
        MqttTlsConfig::in_dir(&self.node_dir(node), &node.to_string())
    }

    /// The broker's folder (`server.pem`, `server.key`, `acl`, `mosquitto.conf`).
    pub fn broker_dir(&self) -> PathBuf {
        self.dir.join("broker")
    }

    /// The mosquitto lines of one TLS listener on `port` (on `bind` if given) with client
    /// certificates required, the certificate's CN as the user name and the ACL file.
    pub fn mosquitto_listener(&self, port: u16, bind: Option<&str>) -> String {
        let b = self.broker_dir();
        let mut s = String::new();
        let _ = writeln!(s, "per_listener_settings false");
        let _ = writeln!(s, "allow_anonymous false");
        let _ = writeln!(
            s,
            "listener {port}{}",
            bind.map(|b| format!(" {b}")).unwrap_or_default()
        );
        let _ = writeln!(s, "cafile {}", b.join("ca.pem").display());
        let _ = writeln!(s, "certfile {}", b.join("server.pem").display());
        let _ = writeln!(s, "keyfile {}", b.join("server.key").display());
        let _ = writeln!(s, "tls_version tlsv1.2");
        let _ = writeln!(s, "require_certificate true");
        let _ = writeln!(s, "use_identity_as_username true");
        let _ = writeln!(s, "acl_file {}", b.join("acl").display());
        s
    }
}

/// The mosquitto ACL of a mission: one `user` block per node (its certificate's CN).
pub fn acl(mission: &MissionId, drones: &[DroneId]) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# cairn-gcs provision: broker ACL of mission {mission} (mosquitto acl_file).\n\
         # The user is the client certificate's common name (use_identity_as_username).\n\
         # Anything not granted here is refused: a drone publishes only under its own node,\n\
         # reads only its own command topics and the GCS's broadcasts; only the GCS sends\n\
         # tasks, commands, decisions, acks and the briefing."
    );
    let _ = writeln!(s, "\nuser gcs");
    for c in DRONE_PUBLISHES {
        let _ = writeln!(s, "topic read {}", topics::all_drones_filter(mission, c));
    }
    for d in drones {
        for c in GCS_TO_DRONE {
            let _ = writeln!(s, "topic write {}", topics::drone_topic(mission, d, c));
        }
    }
    // Everything under its own node: the broadcasts the drones read, and the approval
    // requests it publishes for operator tools (found by the mission test's broker log).
    let _ = writeln!(s, "topic write {ROOT}/{mission}/gcs/#");
    for d in drones {
        let _ = writeln!(s, "\nuser {d}");
        for c in DRONE_PUBLISHES {
            let _ = writeln!(s, "topic write {}", topics::drone_topic(mission, d, c));
        }
        for c in GCS_TO_DRONE {
            let _ = writeln!(s, "topic read {}", topics::drone_topic(mission, d, c));
        }
        for c in GCS_BROADCASTS {
            let _ = writeln!(s, "topic read {}", topics::gcs_topic(mission, c));
        }
    }
    s
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ProvisionError + '_ {
    move |source| ProvisionError::Io {
        path: path.to_owned(),
        source,
    }
}

/// Writes `text` to `path`; `secret` files are created 0600 (never readable by others, not
/// even for a moment).
fn write(path: &Path, text: &str, secret: bool) -> Result<(), ProvisionError> {
    use std::io::Write as _;
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt as _;
        o.mode(if secret { 0o600 } else { 0o644 });
    }
    let mut f = o.open(path).map_err(io(path))?;
    #[cfg(unix)]
    if secret {
        // An existing file (--force) keeps its old mode through open(): set it.
        use std::os::unix::fs::PermissionsExt as _;
        f.set_permissions(std::fs::Permissions::from_mode(0o600))
            .map_err(io(path))?;
    }
    f.write_all(text.as_bytes()).map_err(io(path))
}

fn mkdir(path: &Path) -> Result<(), ProvisionError> {
    std::fs::create_dir_all(path).map_err(io(path))
}

/// Whether `dir` holds a key or a CA already.
fn holds_keys(dir: &Path) -> bool {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return false;
    };
    rd.flatten().any(|e| {
        let p = e.path();
        if p.is_dir() {
            holds_keys(&p)
        } else {
            p.extension().is_some_and(|x| x == "key")
                || p.file_name().is_some_and(|n| n == "ca.pem")
        }
    })
}

fn params(
    cn: &str,
    sans: Vec<String>,
    opts: &ProvisionOptions,
) -> Result<CertificateParams, ProvisionError> {
    let cert = |source| ProvisionError::Cert {
        node: cn.to_owned(),
        source,
    };
    let mut p = CertificateParams::new(sans).map_err(cert)?;
    let mut dn = DistinguishedName::new();
    dn.push(DnType::CommonName, cn);
    dn.push(
        DnType::OrganizationName,
        format!("CAIRN mission {}", opts.mission),
    );
    p.distinguished_name = dn;
    let now = time::OffsetDateTime::now_utc();
    p.not_before = now - time::Duration::hours(1);
    p.not_after = now + time::Duration::days(i64::from(opts.valid_days));
    Ok(p)
}

/// Makes the mission CA, every node's certificate and key, the broker's, the ACL and the
/// config snippets in `opts.out`.
pub fn provision(opts: &ProvisionOptions) -> Result<Provisioned, ProvisionError> {
    if opts.drones.is_empty() {
        return Err(ProvisionError::Invalid("no drones to provision".into()));
    }
    if opts.broker_port == 0 {
        return Err(ProvisionError::Invalid(
            "--broker-port: must not be 0".into(),
        ));
    }
    if !(1..=36500).contains(&opts.valid_days) {
        return Err(ProvisionError::Invalid(format!(
            "--valid-days {}: must be in 1..=36500",
            opts.valid_days
        )));
    }
    for h in &opts.broker_hosts {
        if h.trim().is_empty() || h.contains(char::is_whitespace) {
            return Err(ProvisionError::Invalid(format!(
                "--broker-host `{h}`: a DNS name or an IP address"
            )));
        }
    }
    if holds_keys(&opts.out) && !opts.force {
        return Err(ProvisionError::Exists(opts.out.clone()));
    }
    mkdir(&opts.out)?;
    let dir = std::fs::canonicalize(&opts.out).map_err(io(&opts.out))?;
    let out = Provisioned {
        dir: dir.clone(),
        mission: opts.mission.clone(),
        drones: opts.drones.clone(),
    };
    let cert_err = |node: &str| {
        let node = node.to_owned();
        move |source| ProvisionError::Cert { node, source }
    };

    // The CA.
    let ca_key = KeyPair::generate().map_err(cert_err("ca"))?;
    let mut ca_params = params(&format!("CAIRN mission {} CA", opts.mission), vec![], opts)?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca_params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_cert = ca_params.self_signed(&ca_key).map_err(cert_err("ca"))?;
    let ca_pem = ca_cert.pem();
    write(&dir.join("ca.pem"), &ca_pem, false)?;
    write(&dir.join("ca.key"), &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca_params, ca_key);

    // One leaf: its key and certificate in `folder` as `<name>.pem/.key`, with the CA.
    let leaf = |folder: &Path,
                name: &str,
                cn: &str,
                sans: Vec<String>,
                server: bool|
     -> Result<(), ProvisionError> {
        mkdir(folder)?;
        let key = KeyPair::generate().map_err(cert_err(cn))?;
        let mut p = params(cn, sans, opts)?;
        p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        p.extended_key_usages = vec![if server {
            ExtendedKeyUsagePurpose::ServerAuth
        } else {
            ExtendedKeyUsagePurpose::ClientAuth
        }];
        p.use_authority_key_identifier_extension = true;
        let cert = p.signed_by(&key, &issuer).map_err(cert_err(cn))?;
        write(&folder.join(format!("{name}.pem")), &cert.pem(), false)?;
        write(
            &folder.join(format!("{name}.key")),
            &key.serialize_pem(),
            true,
        )?;
        write(&folder.join("ca.pem"), &ca_pem, false)
    };

    // The broker.
    let mut sans = vec!["127.0.0.1".to_string(), "localhost".to_string()];
    for h in &opts.broker_hosts {
        if !sans.contains(h) {
            sans.push(h.clone());
        }
    }
    let broker = out.broker_dir();
    leaf(&broker, "server", "cairn-broker", sans, true)?;
    write(
        &broker.join("acl"),
        &acl(&opts.mission, &opts.drones),
        false,
    )?;
    let conf = format!(
        "# cairn-gcs provision: the broker of mission {} (mosquitto 2).\n\
         #   mosquitto -c {}\n\
         # Run as root, mosquitto drops to the `mosquitto` user: that user must read\n\
         # server.key (chown mosquitto {}), or keep `user root` (not advised).\n\
         persistence false\n\
         max_packet_size {}\n\
         {}",
        opts.mission,
        broker.join("mosquitto.conf").display(),
        broker.join("server.key").display(),
        cairn_proto::MAX_MESSAGE_BYTES + 1024,
        out.mosquitto_listener(opts.broker_port, None)
    );
    write(&broker.join("mosquitto.conf"), &conf, false)?;

    let host = opts
        .connect_host
        .clone()
        .or_else(|| opts.broker_hosts.first().cloned())
        .unwrap_or_else(|| "127.0.0.1".into());
    let q = |p: &Path| toml_str(&p.display().to_string());

    // The GCS.
    let gcs = NodeId::Gcs;
    leaf(&out.node_dir(&gcs), "gcs", "gcs", vec![], false)?;
    let t = out.tls(&gcs);
    write(
        &out.node_dir(&gcs).join("mqtt.toml"),
        &format!(
            "# cairn-gcs provision: the GCS's MQTT identity for mission {m}; merge into the\n\
             # `cairn-gcs --config` file. TLS to the broker, checked against the mission CA;\n\
             # the certificate (CN gcs) is the GCS's identity in the broker's ACL.\n\
             [mqtt]\nurl = {url}\nclient_id = \"cairn-gcs\"\n\n[mqtt.tls]\n\
             ca_file = {}\ncert_file = {}\nkey_file = {}\n",
            q(&t.ca_file),
            q(&t.cert_file),
            q(&t.key_file),
            m = opts.mission,
            url = toml_str(&format!("mqtts://{host}:{}", opts.broker_port)),
        ),
        false,
    )?;

    // The drones.
    for d in &opts.drones {
        let node = NodeId::Drone(d.clone());
        leaf(&out.node_dir(&node), d.as_str(), d.as_str(), vec![], false)?;
        let t = out.tls(&node);
        write(
            &out.node_dir(&node).join("onboard-gcs.toml"),
            &format!(
                "# cairn-gcs provision: {d}'s MQTT identity for mission {m}; merge into its\n\
                 # onboard.toml (`drone = \"{d}\"`, `mission = \"{m}\"`). TLS to the broker,\n\
                 # checked against the mission CA; the certificate (CN {d}) is the drone's\n\
                 # identity in the broker's ACL.\n\
                 [gcs]\nhost = {h}\nport = {p}\n\n[gcs.tls]\n\
                 ca_file = {}\ncert_file = {}\nkey_file = {}\n",
                q(&t.ca_file),
                q(&t.cert_file),
                q(&t.key_file),
                m = opts.mission,
                h = toml_str(&host),
                p = opts.broker_port,
            ),
            false,
        )?;
    }
    Ok(out)
}

/// A TOML basic string.
fn toml_str(s: &str) -> String {
    toml::Value::String(s.to_owned()).to_string()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn opts(dir: &Path) -> ProvisionOptions {
        let mut o = ProvisionOptions::new(MissionId::new("bear-lake").unwrap(), 3, dir.join("pki"))
            .unwrap();
        o.broker_hosts = vec!["gcs-laptop.local".into(), "10.0.0.5".into()];
        o
    }

    #[test]
    fn every_node_gets_a_loadable_identity_and_keys_are_private() {
        let dir = tempfile::tempdir().unwrap();
        let p = provision(&opts(dir.path())).unwrap();
        let mut nodes = vec![NodeId::Gcs];
        nodes.extend(p.drones.iter().cloned().map(NodeId::Drone));
        assert_eq!(nodes.len(), 4);
        for n in &nodes {
            let t = p.tls(n);
            t.client_config("mqtt.tls")
                .unwrap_or_else(|e| panic!("{n}: {e}"));
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt as _;
                let mode = std::fs::metadata(&t.key_file).unwrap().permissions().mode();
                assert_eq!(mode & 0o777, 0o600, "{}", t.key_file.display());
            }
        }
        #[cfg(unix)]
        for k in ["ca.key", "broker/server.key"] {
            use std::os::unix::fs::PermissionsExt as _;
            let mode = std::fs::metadata(p.dir.join(k))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o777, 0o600, "{k}");
        }
        // The snippets parse and name the node's own files.
        let gcs: toml::Table =
            toml::from_str(&std::fs::read_to_string(p.dir.join("gcs/mqtt.toml")).unwrap()).unwrap();
        assert_eq!(
            gcs["mqtt"]["url"].as_str(),
            Some("mqtts://gcs-laptop.local:8883")
        );
        let tls: MqttTlsConfig = gcs["mqtt"]["tls"].clone().try_into().unwrap();
        assert_eq!(tls, p.tls(&NodeId::Gcs));
        let uav2: toml::Table =
            toml::from_str(&std::fs::read_to_string(p.dir.join("uav-2/onboard-gcs.toml")).unwrap())
                .unwrap();
        assert_eq!(uav2["gcs"]["port"].as_integer(), Some(8883));
        let tls: MqttTlsConfig = uav2["gcs"]["tls"].clone().try_into().unwrap();
        assert!(tls.cert_file.ends_with("uav-2/uav-2.pem"), "{tls:?}");
        let conf = std::fs::read_to_string(p.dir.join("broker/mosquitto.conf")).unwrap();
        for line in [
            "require_certificate true",
            "use_identity_as_username true",
            "allow_anonymous false",
            "listener 8883\n",
        ] {
            assert!(conf.contains(line), "{line} missing in\n{conf}");
        }
    }

    #[test]
    fn an_existing_mission_is_not_overwritten_without_force() {
        let dir = tempfile::tempdir().unwrap();
        let mut o = opts(dir.path());
        let first = provision(&o).unwrap();
        let key = std::fs::read_to_string(first.dir.join("uav-1/uav-1.key")).unwrap();
        let e = provision(&o).unwrap_err();
        assert!(matches!(e, ProvisionError::Exists(_)), "{e}");
        assert!(e.to_string().contains("--force"), "{e}");
        assert_eq!(
            std::fs::read_to_string(first.dir.join("uav-1/uav-1.key")).unwrap(),
            key
        );
        o.force = true;
        provision(&o).unwrap();
        assert_ne!(
            std::fs::read_to_string(first.dir.join("uav-1/uav-1.key")).unwrap(),
            key
        );
    }

    #[test]
    fn the_acl_gives_each_drone_only_its_own_topics() {
        let m = MissionId::new("m").unwrap();
        let d = |i: u32| DroneId::new(format!("uav-{i}")).unwrap();
        let text = acl(&m, &[d(1), d(2)]);
        let block = |user: &str| -> Vec<String> {
            text.split(&format!("\nuser {user}\n"))
                .nth(1)
                .unwrap()
                .split("\n\n")
                .next()
                .unwrap()
                .lines()
                .map(str::to_owned)
                .collect()
        };
        let uav2 = block("uav-2");
        assert!(uav2.contains(&"topic write cairn/v1/m/uav-2/clues".to_string()));
        assert!(uav2.contains(&"topic read cairn/v1/m/uav-2/tasks".to_string()));
        assert!(uav2.contains(&"topic read cairn/v1/m/gcs/briefing".to_string()));
        // Nothing of another drone's, no wildcard, no command channel to write.
        assert!(
            uav2.iter()
                .all(|l| !l.contains("uav-1") && !l.contains('+') && !l.contains('#'))
        );
        for c in GCS_TO_DRONE {
            assert!(uav2.iter().all(
                |l| !(l.starts_with("topic write") && l.ends_with(&format!("/{}", c.as_str())))
            ));
        }
        let gcs = block("gcs");
        assert!(gcs.contains(&"topic write cairn/v1/m/uav-1/tasks".to_string()));
        assert!(gcs.contains(&"topic write cairn/v1/m/gcs/#".to_string()));
        assert!(gcs.contains(&"topic read cairn/v1/m/+/clues".to_string()));
        assert!(
            gcs.iter()
                .all(|l| !l.starts_with("topic write") || !l.ends_with("/clues"))
        );
    }

    #[test]
    fn bad_options_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let m = MissionId::new("m").unwrap();
        assert!(ProvisionOptions::new(m.clone(), 0, dir.path().into()).is_err());
        let mut o = ProvisionOptions::new(m, 2, dir.path().join("x")).unwrap();
        o.broker_hosts = vec!["two words".into()];
        let e = provision(&o).unwrap_err();
        assert!(e.to_string().contains("--broker-host"), "{e}");
    }
}
