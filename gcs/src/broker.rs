//! The embedded MQTT broker (rumqttd, MQTT 3.1.1) the GCS runs when no external broker is
//! configured: one listener on loopback (or any address), payloads up to 256 KiB (a clue
//! report with its thumbnail fits well under it).

use std::collections::HashMap;
use std::net::SocketAddr;

/// A rumqttd configuration with one MQTT v4 listener on `listen`.
pub fn broker_config_at(listen: SocketAddr) -> rumqttd::Config {
    let mut v4 = HashMap::new();
    v4.insert(
        "v4".to_string(),
        rumqttd::ServerSettings {
            name: "v4".into(),
            listen,
            tls: None,
            next_connection_delay_ms: 1,
            connections: rumqttd::ConnectionSettings {
                connection_timeout_ms: 5000,
                max_payload_size: 256 * 1024,
                max_inflight_count: 200,
                auth: None,
                external_auth: None,
                dynamic_filters: true,
            },
        },
    );
    rumqttd::Config {
        id: 0,
        router: rumqttd::RouterConfig {
            max_connections: 64,
            max_outgoing_packet_count: 200,
            max_segment_size: 10 * 1024 * 1024,
            max_segment_count: 10,
            custom_segment: None,
            initialized_filters: None,
            shared_subscriptions_strategy: Default::default(),
        },
        v4: Some(v4),
        v5: None,
        ws: None,
        cluster: None,
        console: None,
        bridge: None,
        prometheus: None,
        metrics: None,
    }
}

/// [`broker_config_at`] on `127.0.0.1:port`.
pub fn broker_config(port: u16) -> rumqttd::Config {
    broker_config_at(SocketAddr::from(([127, 0, 0, 1], port)))
}

/// Starts the broker on its own thread; it runs until the process exits. Returns once the
/// listener accepts connections (or after `wait` if it never does, e.g. the port is taken;
/// the error is logged).
pub fn spawn(listen: SocketAddr, wait: std::time::Duration) -> bool {
    std::thread::Builder::new()
        .name("cairn-broker".into())
        .spawn(move || {
            let mut b = rumqttd::Broker::new(broker_config_at(listen));
            if let Err(e) = b.start() {
                tracing::error!(error = %e, %listen, "embedded MQTT broker stopped");
            }
        })
        .is_ok()
        && wait_ready(listen, wait)
}

/// Waits until the broker at `addr` (ours or another, e.g. mosquitto) answers an MQTT
/// CONNECT with a CONNACK; false after `wait`.
/// (A bare TCP connect-and-drop would make rumqttd log "Error while handling MQTT connect
/// packet" at ERROR on every healthy start.)
pub fn wait_ready(addr: SocketAddr, wait: std::time::Duration) -> bool {
    wait_ready_with(addr, wait, None)
}

/// [`wait_ready`] over TLS with a node's mission certificates (a broker that requires
/// client certificates answers nothing else).
pub fn wait_ready_with(
    addr: SocketAddr,
    wait: std::time::Duration,
    tls: Option<&cairn_proto::mqtt_tls::MqttTlsConfig>,
) -> bool {
    let transport = match tls.map(|t| t.client_config("tls")) {
        None => rumqttc::Transport::Tcp,
        Some(Ok(c)) => rumqttc::Transport::tls_with_config(c.into()),
        Some(Err(e)) => {
            tracing::warn!(error = %e, "broker probe: cannot use the TLS files");
            return false;
        }
    };
    let end = std::time::Instant::now() + wait;
    let probe = if addr.ip().is_unspecified() {
        SocketAddr::from(([127, 0, 0, 1], addr.port()))
    } else {
        addr
    };
    while std::time::Instant::now() < end {
        // Its own thread: rumqttc's blocking client runs a runtime, and callers may be async.
        let t = transport.clone();
        let ready =
            std::thread::spawn(move || mqtt_ready(probe, std::time::Duration::from_millis(500), t))
                .join()
                .unwrap_or(false);
        if ready {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    false
}

/// One MQTT session: CONNECT, then CONNACK within `timeout`, then the socket closes. (No
/// DISCONNECT packet: rumqttd 0.20 then reports the connection's end twice, the second time
/// at ERROR as "already gone"; a closed socket after CONNACK is logged at INFO.)
fn mqtt_ready(
    addr: SocketAddr,
    timeout: std::time::Duration,
    transport: rumqttc::Transport,
) -> bool {
    use rumqttc::{Event, Incoming, MqttOptions};
    let id = format!("cairn-broker-probe-{}", std::process::id());
    let mut opts = MqttOptions::new(id, addr.ip().to_string(), addr.port());
    opts.set_clean_session(true);
    opts.set_transport(transport);
    let (_client, mut conn) = rumqttc::Client::new(opts, 4);
    let end = std::time::Instant::now() + timeout;
    while let Some(left) = end.checked_duration_since(std::time::Instant::now()) {
        match conn.recv_timeout(left) {
            Ok(Ok(Event::Incoming(Incoming::ConnAck(_)))) => return true,
            Ok(Ok(_)) => {}
            Ok(Err(_)) | Err(_) => return false,
        }
    }
    false
}
