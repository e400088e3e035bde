//! The network-namespace topology of `cairn mission --processes --netns` and the fault
//! campaign's `netns` cases: a drone's namespace reaches the radio bridge and the
//! flight-controller bridge; cutting its radio cuts that and nothing else; a rate limit is a
//! token bucket on its veth; everything is gone after drop. Needs root (skipped with the
//! reason otherwise).

use std::net::{SocketAddr, TcpListener};
use std::process::Command;
use std::time::Duration;

use cairn::mission::netns::{self, Netns, Node};

/// Connects from `node`'s namespace to `addr` with bash's `/dev/tcp`, within 2 s.
fn connects(n: &Netns, node: Node, addr: SocketAddr) -> bool {
    Command::new("ip")
        .args([
            "netns",
            "exec",
            &n.ns_name(node),
            "timeout",
            "2",
            "bash",
            "-c",
        ])
        .arg(format!("echo hi > /dev/tcp/{}/{}", addr.ip(), addr.port()))
        .status()
        .map(|s| s.success())
        .unwrap_or(false)
}

fn listen(ip: std::net::Ipv4Addr) -> (TcpListener, SocketAddr) {
    let l = TcpListener::bind((ip, 0)).expect("listen on a bridge address");
    let a = l.local_addr().expect("addr");
    l.set_nonblocking(true).expect("nonblocking");
    (l, a)
}

fn ip_output(args: &[&str]) -> String {
    let o = Command::new("ip").args(args).output().expect("ip");
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn a_cut_radio_stops_that_drone_only_and_the_topology_is_removed_after() {
    if let Some(why) = netns::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let n = Netns::create(2).expect("namespaces");
    let names = n.namespaces();
    assert_eq!(names.len(), 4, "broker, gcs, two drones: {names:?}");
    let (_radio, radio) = listen(n.host_radio_ip());
    let (_fc, fc) = listen(n.host_fc_ip());

    for node in [Node::Broker, Node::Gcs, Node::Drone(0), Node::Drone(1)] {
        assert!(
            connects(&n, node, radio),
            "{node:?} reaches the radio bridge"
        );
    }
    assert!(
        connects(&n, Node::Drone(0), fc),
        "uav-1 reaches the fc bridge"
    );
    assert!(
        !connects(&n, Node::Gcs, fc),
        "the GCS has no leg on the flight-controller bridge"
    );

    n.set_radio(0, false).expect("cut");
    assert!(!connects(&n, Node::Drone(0), radio), "uav-1's radio is cut");
    assert!(connects(&n, Node::Drone(1), radio), "uav-2's radio is not");
    assert!(
        connects(&n, Node::Drone(0), fc),
        "uav-1's flight-controller link stays up while its radio is cut"
    );
    n.set_radio(0, true).expect("restore");
    // The bridge port forwards again once it is up (no STP on the bridge).
    let back = (0..10).any(|_| {
        std::thread::sleep(Duration::from_millis(200));
        connects(&n, Node::Drone(0), radio)
    });
    assert!(back, "uav-1's radio is back");

    n.set_rate(1, Some(32_000)).expect("rate");
    let host = Command::new("tc")
        .args(["qdisc", "show"])
        .output()
        .expect("tc");
    let host = String::from_utf8_lossy(&host.stdout).into_owned();
    assert!(
        host.lines()
            .any(|l| l.contains("tbf") && l.contains(&n.drone_radio_veth(1))),
        "a token bucket on uav-2's host end: {host}"
    );
    let inner = Command::new("ip")
        .args([
            "netns",
            "exec",
            &n.ns_name(Node::Drone(1)),
            "tc",
            "qdisc",
            "show",
        ])
        .output()
        .expect("tc");
    let inner = String::from_utf8_lossy(&inner.stdout).into_owned();
    assert!(
        inner.contains("tbf"),
        "a token bucket in uav-2's namespace: {inner}"
    );
    assert!(connects(&n, Node::Drone(1), radio), "slowed, not cut");
    n.set_rate(1, None).expect("unlimited");

    drop(n);
    let left = ip_output(&["netns", "list"]);
    for ns in &names {
        assert!(!left.contains(ns.as_str()), "{ns} left behind: {left}");
    }
}

#[test]
fn two_topologies_at_once_get_different_tags() {
    if let Some(why) = netns::unavailable() {
        eprintln!("skipped: {why}");
        return;
    }
    let a = Netns::create(1).expect("first");
    let b = Netns::create(1).expect("second");
    assert_ne!(a.host_radio_ip(), b.host_radio_ip());
    assert!(a.namespaces().iter().all(|x| !b.namespaces().contains(x)));
}
