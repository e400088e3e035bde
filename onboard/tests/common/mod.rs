//! Shared by the onboard integration tests that run the real binary: a free port and an
//! in-process MQTT broker (rumqttd, MQTT v4) on loopback.

pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

/// The GCS's embedded broker on `127.0.0.1:port`, once it answers MQTT CONNECT.
pub fn broker(port: u16) {
    let listen = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    assert!(
        cairn_gcs::broker::spawn(listen, std::time::Duration::from_secs(20)),
        "the embedded broker did not come up on {listen}"
    );
}
