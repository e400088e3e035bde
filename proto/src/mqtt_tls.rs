//! TLS to the MQTT broker with the mission's certificates (feature `mqtt-tls`; issue 18).
//!
//! `cairn-gcs provision` makes a mission CA, a certificate and key per node (the drones and
//! the GCS, common name = the node id used in topics, [`crate::NodeId`]) and the broker's
//! server certificate. Every MQTT client of the mission (each agent, the GCS) is configured
//! with the same three files ([`MqttTlsConfig`]): the broker's certificate is checked against
//! the mission CA only (no system roots), and the node's own certificate is presented, so the
//! broker knows who it is (mosquitto `use_identity_as_username`) and its ACLs apply.
//!
//! The one place that reads the files and builds a [`rustls::ClientConfig`] (ring provider);
//! the onboard and GCS shells hand it to rumqttc. Like `frames`, this is opt-in IO in a crate
//! that otherwise has none.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rustls::pki_types::pem::PemObject;
use rustls::pki_types::{CertificateDer, PrivateKeyDer};
use serde::{Deserialize, Serialize};

/// `[gcs.tls]` (onboard) or `[mqtt.tls]` (GCS): the files of this node's MQTT identity, as
/// `cairn-gcs provision` writes them. Relative paths are relative to the working directory.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MqttTlsConfig {
    /// PEM file of the mission CA (`ca.pem`); the broker's certificate must chain to it.
    pub ca_file: PathBuf,
    /// PEM file of this node's certificate (`<node>.pem`), signed by the mission CA, common
    /// name = the node id (`uav-3`, `gcs`); presented to the broker.
    pub cert_file: PathBuf,
    /// PEM file of that certificate's private key (`<node>.key`, PKCS#8). Must not be
    /// readable by group or others (mode 0600).
    pub key_file: PathBuf,
}

/// A bad TLS file or setting, naming the config field and the file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} `{path}`: {reason}")]
pub struct TlsError {
    /// The config field, e.g. `gcs.tls.key_file`.
    pub field: String,
    pub path: String,
    pub reason: String,
}

impl MqttTlsConfig {
    /// The files of `dir` as `cairn-gcs provision` names them for `node` (`ca.pem`,
    /// `<node>.pem`, `<node>.key`).
    pub fn in_dir(dir: &Path, node: &str) -> Self {
        MqttTlsConfig {
            ca_file: dir.join("ca.pem"),
            cert_file: dir.join(format!("{node}.pem")),
            key_file: dir.join(format!("{node}.key")),
        }
    }

    /// Reads the three files and builds the client configuration: only the mission CA is
    /// trusted, this node's certificate is presented. `section` prefixes the field names in
    /// errors (`gcs.tls` gives `gcs.tls.ca_file`).
    pub fn client_config(&self, section: &str) -> Result<rustls::ClientConfig, TlsError> {
        let err = |field: &str, path: &Path, reason: String| TlsError {
            field: format!("{section}.{field}"),
            path: path.display().to_string(),
            reason,
        };
        let cas = read_certs(&self.ca_file).map_err(|r| err("ca_file", &self.ca_file, r))?;
        let mut roots = rustls::RootCertStore::empty();
        for c in cas {
            roots
                .add(c)
                .map_err(|e| err("ca_file", &self.ca_file, format!("not a usable CA: {e}")))?;
        }
        let chain =
            read_certs(&self.cert_file).map_err(|r| err("cert_file", &self.cert_file, r))?;
        check_key_mode(&self.key_file).map_err(|r| err("key_file", &self.key_file, r))?;
        let key = read_key(&self.key_file).map_err(|r| err("key_file", &self.key_file, r))?;
        // ring, not aws-lc-rs (it needs cmake to build); ring has no post-quantum key
        // exchange, hence rustls's deprecation of this function. X25519/P-256 it is.
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|e| err("ca_file", &self.ca_file, e.to_string()))?
            .with_root_certificates(roots)
            .with_client_auth_cert(chain, key)
            .map_err(|e| {
                err(
                    "key_file",
                    &self.key_file,
                    format!(
                        "does not go with cert_file `{}`: {e}",
                        self.cert_file.display()
                    ),
                )
            })
    }
}

fn read(path: &Path) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("cannot read: {e}"))
}

fn read_certs(path: &Path) -> Result<Vec<CertificateDer<'static>>, String> {
    let bytes = read(path)?;
    let certs = CertificateDer::pem_slice_iter(&bytes)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| format!("not a PEM certificate file: {e}"))?;
    if certs.is_empty() {
        return Err("holds no PEM certificate (`-----BEGIN CERTIFICATE-----`)".into());
    }
    Ok(certs)
}

fn read_key(path: &Path) -> Result<PrivateKeyDer<'static>, String> {
    let bytes = read(path)?;
    PrivateKeyDer::from_pem_slice(&bytes).map_err(|e| format!("not a PEM private key: {e}"))
}

/// A private key readable by group or others is refused (as ssh does).
fn check_key_mode(path: &Path) -> Result<(), String> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let meta = std::fs::metadata(path).map_err(|e| format!("cannot read: {e}"))?;
        let mode = meta.permissions().mode() & 0o777;
        if mode & 0o077 != 0 {
            return Err(format!(
                "mode {mode:04o} lets group or others read the key; chmod 600 it"
            ));
        }
    }
    #[cfg(not(unix))]
    let _ = path;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn write(dir: &Path, name: &str, text: &str, mode: u32) -> PathBuf {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt as _;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(mode)).unwrap();
        }
        #[cfg(not(unix))]
        let _ = mode;
        p
    }

    #[test]
    fn missing_and_bad_files_are_refused_naming_the_field_and_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = MqttTlsConfig::in_dir(dir.path(), "uav-1");
        let e = cfg.client_config("gcs.tls").unwrap_err();
        assert_eq!(e.field, "gcs.tls.ca_file");
        assert!(e.to_string().contains("ca.pem"), "{e}");
        assert!(e.reason.contains("cannot read"), "{e}");

        write(dir.path(), "ca.pem", "not a certificate\n", 0o644);
        let e = cfg.client_config("mqtt.tls").unwrap_err();
        assert_eq!(e.field, "mqtt.tls.ca_file");
        assert!(e.reason.contains("no PEM certificate"), "{e}");

        // A PEM block that is not a certificate's DER.
        let junk = "-----BEGIN CERTIFICATE-----\nAAAA\n-----END CERTIFICATE-----\n";
        write(dir.path(), "ca.pem", junk, 0o644);
        let e = cfg.client_config("gcs.tls").unwrap_err();
        assert_eq!(e.field, "gcs.tls.ca_file", "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn a_key_others_can_read_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let key = write(dir.path(), "uav-1.key", "x", 0o644);
        let e = check_key_mode(&key).unwrap_err();
        assert!(e.contains("0644") && e.contains("chmod 600"), "{e}");
        let key = write(dir.path(), "uav-2.key", "x", 0o600);
        assert!(check_key_mode(&key).is_ok());
    }
}
