//! The deployed topology on one machine (issue 20): the broker, the GCS and each drone's agent
//! in a network namespace of its own, joined by a bridge (the radio, `10.201.T.0/24`), so a
//! fault hits one drone's link and nothing else. The flight-controller links run on a second
//! bridge (`10.202.T.0/24`; the simulator stays in the host namespace and stands in for every
//! vehicle's autopilot), so cutting a drone's radio leaves its autopilot link alone. The host
//! namespace has `.254` on both bridges (the runner reads the GCS's API over the radio bridge).
//!
//! Faults without `tc netem` (this machine's kernel has none): a cut sets the host end of the
//! drone's radio veth down (the drone's side loses carrier and its packets vanish, as a radio
//! out of range does; nothing is refused, so TCP only times out); a rate limit is a `tbf`
//! qdisc on both ends. Needs root and iproute2; everything made is removed on drop, also after a
//! failed run, and a run killed outright leaves a pid file by which the next run reclaims it.

use std::net::Ipv4Addr;
use std::process::Command;

use anyhow::{Context as _, bail};

/// A node of the topology.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Node {
    Broker,
    Gcs,
    /// Drone `i` (0 = `uav-1`): its agent.
    Drone(usize),
}

/// Namespaces, veth pairs and bridges made for one mission; removed on drop.
#[derive(Debug)]
pub struct Netns {
    tag: u8,
    drones: usize,
}

/// Why namespaces cannot be made here, if they cannot (`None`: they can).
pub fn unavailable() -> Option<String> {
    if effective_uid() != Some(0) {
        return Some("network namespaces need root (`ip netns add`); run as root".into());
    }
    match Command::new("ip").arg("-V").output() {
        Ok(o) if o.status.success() => None,
        _ => Some("`ip` (iproute2) is not installed".into()),
    }
}

/// The effective uid, from `/proc/self/status` (`Uid: real effective saved fs`).
fn effective_uid() -> Option<u32> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("Uid:"))?;
    line.split_whitespace().nth(2)?.parse().ok()
}

fn run(args: &[&str]) -> anyhow::Result<()> {
    let out = Command::new(args[0])
        .args(&args[1..])
        .output()
        .with_context(|| format!("starting `{}`", args.join(" ")))?;
    if !out.status.success() {
        bail!(
            "`{}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        );
    }
    Ok(())
}

fn pid_alive(pid: u32) -> bool {
    std::path::Path::new(&format!("/proc/{pid}")).exists()
}

const RUN_DIR: &str = "/run/cairn-netns";

impl Netns {
    /// Makes the topology for `drones` drones under the first free tag.
    pub fn create(drones: usize) -> anyhow::Result<Netns> {
        if let Some(why) = unavailable() {
            bail!("{why}");
        }
        anyhow::ensure!(
            (1..=200).contains(&drones),
            "{drones} drones: the namespace topology takes 1 to 200"
        );
        std::fs::create_dir_all(RUN_DIR).with_context(|| RUN_DIR.to_string())?;
        // Claim a tag: its pid file is created exclusively; a file whose process is gone is
        // a killed run's, reclaimed (its namespaces removed) before it is claimed again.
        for tag in 1..=250u8 {
            let pid_file = format!("{RUN_DIR}/{tag}.pid");
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&pid_file)
            {
                Ok(mut f) => {
                    use std::io::Write as _;
                    writeln!(f, "{}", std::process::id())?;
                    let n = Netns { tag, drones };
                    n.remove_links();
                    n.build()
                        .with_context(|| format!("building the namespace topology (tag {tag})"))?;
                    return Ok(n);
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let owner = std::fs::read_to_string(&pid_file)
                        .ok()
                        .and_then(|s| s.trim().parse::<u32>().ok());
                    if owner.is_some_and(pid_alive) {
                        continue;
                    }
                    // Stale (or being written this instant: then the retry loses the race
                    // and moves on).
                    if owner.is_some() {
                        Netns { tag, drones }.remove_links();
                        let _ = std::fs::remove_file(&pid_file);
                    }
                }
                Err(e) => return Err(e).with_context(|| pid_file.clone()),
            }
        }
        bail!("every namespace tag (1-250) is in use (see {RUN_DIR})")
    }

    /// `node`'s namespace.
    pub fn ns_name(&self, node: Node) -> String {
        match node {
            Node::Broker => format!("cairn{}-broker", self.tag),
            Node::Gcs => format!("cairn{}-gcs", self.tag),
            Node::Drone(i) => format!("cairn{}-uav-{}", self.tag, i + 1),
        }
    }

    fn short(node: Node) -> String {
        match node {
            Node::Broker => "b".into(),
            Node::Gcs => "g".into(),
            Node::Drone(i) => (i + 1).to_string(),
        }
    }

    /// Host end of `node`'s radio veth (15 characters at most, as the kernel wants).
    fn radio_host(&self, node: Node) -> String {
        format!("cr{}r{}", self.tag, Self::short(node))
    }

    /// The host end of drone `i`'s radio veth (where a cut is made).
    pub fn drone_radio_veth(&self, i: usize) -> String {
        self.radio_host(Node::Drone(i))
    }

    fn fc_host(&self, i: usize) -> String {
        format!("cr{}f{}", self.tag, i + 1)
    }

    fn bridges(&self) -> [String; 2] {
        [format!("cr{}radio", self.tag), format!("cr{}fc", self.tag)]
    }

    fn nodes(&self) -> Vec<Node> {
        let mut v = vec![Node::Broker, Node::Gcs];
        v.extend((0..self.drones).map(Node::Drone));
        v
    }

    /// `node`'s address on the radio bridge.
    pub fn radio_ip(&self, node: Node) -> Ipv4Addr {
        let host = match node {
            Node::Broker => 1,
            Node::Gcs => 2,
            Node::Drone(i) => 10 + i as u8,
        };
        Ipv4Addr::new(10, 201, self.tag, host)
    }

    /// The host namespace's address on the radio bridge.
    pub fn host_radio_ip(&self) -> Ipv4Addr {
        Ipv4Addr::new(10, 201, self.tag, 254)
    }

    /// Drone `i`'s address on the flight-controller bridge.
    pub fn fc_ip(&self, i: usize) -> Ipv4Addr {
        Ipv4Addr::new(10, 202, self.tag, 10 + i as u8)
    }

    /// The host namespace's (the simulator's) address on the flight-controller bridge.
    pub fn host_fc_ip(&self) -> Ipv4Addr {
        Ipv4Addr::new(10, 202, self.tag, 254)
    }

    fn build(&self) -> anyhow::Result<()> {
        let [radio, fc] = self.bridges();
        for (br, net) in [(&radio, 201), (&fc, 202)] {
            run(&["ip", "link", "add", br, "type", "bridge"])?;
            let addr = format!("10.{net}.{}.254/24", self.tag);
            run(&["ip", "addr", "add", &addr, "dev", br])?;
            run(&["ip", "link", "set", br, "up"])?;
        }
        for node in self.nodes() {
            let ns = self.ns_name(node);
            run(&["ip", "netns", "add", &ns])?;
            run(&["ip", "-n", &ns, "link", "set", "lo", "up"])?;
            let mut legs = vec![(self.radio_host(node), "radio", &radio, self.radio_ip(node))];
            if let Node::Drone(i) = node {
                legs.push((self.fc_host(i), "fc", &fc, self.fc_ip(i)));
            }
            for (host, inner, br, ip) in legs {
                run(&[
                    "ip", "link", "add", &host, "type", "veth", "peer", "name", inner, "netns", &ns,
                ])?;
                run(&["ip", "link", "set", &host, "master", br, "up"])?;
                run(&[
                    "ip",
                    "-n",
                    &ns,
                    "addr",
                    "add",
                    &format!("{ip}/24"),
                    "dev",
                    inner,
                ])?;
                run(&["ip", "-n", &ns, "link", "set", inner, "up"])?;
            }
        }
        Ok(())
    }

    /// Removes whatever of this tag's topology exists. The veth pairs go first and by
    /// name: a deleted namespace takes its ends along only later (the kernel cleans up
    /// namespaces asynchronously), and the next topology must not find them still there.
    fn remove_links(&self) {
        let quiet = |args: &[&str]| {
            let _ = Command::new(args[0]).args(&args[1..]).output();
        };
        let out = |args: &[&str]| {
            Command::new(args[0])
                .args(&args[1..])
                .output()
                .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
                .unwrap_or_default()
        };
        let veth = [format!("cr{}r", self.tag), format!("cr{}f", self.tag)];
        let bridges = self.bridges();
        // `ip -o link`: "7: cr1r1@if6: <...>"; the name is the second field, up to any `@`.
        for line in out(&["ip", "-o", "link", "show"]).lines() {
            let Some(name) = line.split_whitespace().nth(1) else {
                continue;
            };
            let name = name.trim_end_matches(':');
            let name = name.split('@').next().unwrap_or(name);
            if veth.iter().any(|p| name.starts_with(p.as_str())) {
                quiet(&["ip", "link", "del", name]);
            }
        }
        let prefix = format!("cairn{}-", self.tag);
        for line in out(&["ip", "netns", "list"]).lines() {
            if let Some(ns) = line.split_whitespace().next()
                && ns.starts_with(&prefix)
            {
                quiet(&["ip", "netns", "del", ns]);
            }
        }
        for br in bridges {
            quiet(&["ip", "link", "del", &br]);
        }
    }

    /// Cuts (`up = false`) or restores drone `i`'s radio.
    pub fn set_radio(&self, i: usize, up: bool) -> anyhow::Result<()> {
        anyhow::ensure!(i < self.drones, "no drone {i} in the topology");
        let state = if up { "up" } else { "down" };
        run(&["ip", "link", "set", &self.radio_host(Node::Drone(i)), state])
    }

    /// Limits drone `i`'s radio to `bits_per_s` each way (`None`: unlimited), with a token
    /// bucket filter on both ends of its veth.
    pub fn set_rate(&self, i: usize, bits_per_s: Option<u64>) -> anyhow::Result<()> {
        anyhow::ensure!(i < self.drones, "no drone {i} in the topology");
        let host = self.radio_host(Node::Drone(i));
        let ns = self.ns_name(Node::Drone(i));
        let ends: [Vec<&str>; 2] = [vec!["tc"], vec!["ip", "netns", "exec", &ns, "tc"]];
        for (end, dev) in ends.iter().zip([host.as_str(), "radio"]) {
            let mut del = end.clone();
            del.extend(["qdisc", "del", "dev", dev, "root"]);
            let _ = Command::new(del[0]).args(&del[1..]).output();
            if let Some(bps) = bits_per_s {
                let rate = format!("{bps}bit");
                // A burst of a few packets; up to 2 s of queue before tbf drops.
                let burst = format!("{}", (bps / 8 / 10).max(3000));
                let limit = format!("{}", (bps / 8 * 2).max(6000));
                let mut add = end.clone();
                add.extend([
                    "qdisc", "add", "dev", dev, "root", "tbf", "rate", &rate, "burst", &burst,
                    "limit", &limit,
                ]);
                run(&add)?;
            }
        }
        Ok(())
    }

    /// The namespace names (for a report or a leak check).
    pub fn namespaces(&self) -> Vec<String> {
        self.nodes().into_iter().map(|n| self.ns_name(n)).collect()
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        self.remove_links();
        let _ = std::fs::remove_file(format!("{RUN_DIR}/{}.pid", self.tag));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_fit_the_kernel_limit_and_addresses_do_not_collide() {
        let n = std::mem::ManuallyDrop::new(Netns {
            tag: 250,
            drones: 200,
        });
        let mut ips = std::collections::BTreeSet::new();
        for node in n.nodes() {
            assert!(n.radio_host(node).len() <= 15, "{}", n.radio_host(node));
            assert!(ips.insert(n.radio_ip(node)), "{node:?}");
            if let Node::Drone(i) = node {
                assert!(n.fc_host(i).len() <= 15);
                assert_ne!(n.fc_ip(i), n.host_fc_ip());
            }
        }
        assert!(!ips.contains(&n.host_radio_ip()));
        for b in n.bridges() {
            assert!(b.len() <= 15, "{b}");
        }
    }
}
