//! An MQTT broker (rumqttd) on `127.0.0.1:PORT` as its own process, so a test can kill it
//! mid-flight and start it again on the same port. Usage: `cairn-test-broker PORT`.

fn main() {
    let port: u16 = match std::env::args().nth(1).and_then(|p| p.parse().ok()) {
        Some(p) => p,
        None => {
            eprintln!("usage: cairn-test-broker PORT");
            std::process::exit(2);
        }
    };
    let mut broker = rumqttd::Broker::new(cairn::broker_config(port));
    if let Err(e) = broker.start() {
        eprintln!("broker failed: {e}");
        std::process::exit(1);
    }
}
