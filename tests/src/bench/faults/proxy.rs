//! Loopback relays that put a network fault between two parts of the deployed topology
//! without privileges (the unprivileged stand-in for `ip netns` + `tc netem`):
//!
//! - [`TcpRelay`]: a drone's MQTT connection to the broker. It can delay (with jitter),
//!   "lose" (a lost TCP segment is retransmitted after a retransmission timeout, so the
//!   application sees the stall, in order: head-of-line blocking), limit the rate,
//!   black-hole (a partition: nothing passes either way, connections stay open until an end
//!   gives up, new connections are accepted and held) and cut (every connection closed at
//!   once and new ones refused, as a link that goes down hard).
//! - [`UdpRelay`]: an agent's MAVLink link to its flight controller (UDP), which can drop
//!   everything (a cut radio/serial link) or a share of datagrams.
//!
//! Every relay runs on threads of its own and stops when dropped. Times are wall time: the
//! fault campaign divides the cases' mission-time figures by the mission's speed-up.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};

/// How a link behaves now. The default passes everything at once.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkFault {
    /// Share of chunks lost (each retransmitted after `rto`, doubling while it is lost
    /// again).
    pub loss: f64,
    /// The retransmission timeout a lost chunk waits.
    pub rto: Duration,
    /// One-way delay added to every chunk.
    pub delay: Duration,
    /// Uniform jitter, ± this, on top of the delay (order is kept: TCP delivers in order).
    pub jitter: Duration,
    /// Bytes per second (0 = unlimited).
    pub rate_bps: u64,
    /// A partition: nothing passes, connections are held open.
    pub blackhole: bool,
    /// The link is down hard: connections are closed and new ones refused.
    pub cut: bool,
}

/// What a relay saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RelayStats {
    pub connections: u64,
    pub refused: u64,
    pub closed_by_cut: u64,
    pub chunks: u64,
    pub lost_chunks: u64,
    pub bytes: u64,
}

struct Shared {
    fault: Mutex<LinkFault>,
    stop: AtomicBool,
    /// Bumped by every cut: connections of an older generation close.
    generation: AtomicU64,
    stats: Mutex<RelayStats>,
    rng: Mutex<rand_chacha::ChaCha8Rng>,
}

impl Shared {
    fn fault(&self) -> LinkFault {
        self.fault.lock().map(|f| f.clone()).unwrap_or_default()
    }
    fn count(&self, f: impl FnOnce(&mut RelayStats)) {
        if let Ok(mut s) = self.stats.lock() {
            f(&mut s);
        }
    }
}

/// A TCP relay from a loopback port to `upstream`.
pub struct TcpRelay {
    port: u16,
    shared: Arc<Shared>,
}

impl TcpRelay {
    /// Listens on a free loopback port and relays every connection to `upstream`.
    pub fn start(upstream: SocketAddr, seed: u64) -> std::io::Result<TcpRelay> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let port = listener.local_addr()?.port();
        let shared = Arc::new(Shared {
            fault: Mutex::new(LinkFault::default()),
            stop: AtomicBool::new(false),
            generation: AtomicU64::new(0),
            stats: Mutex::new(RelayStats::default()),
            rng: Mutex::new(rand_chacha::ChaCha8Rng::seed_from_u64(seed)),
        });
        let s = shared.clone();
        std::thread::Builder::new()
            .name(format!("tcp-relay-{port}"))
            .spawn(move || accept_loop(listener, upstream, s))?;
        Ok(TcpRelay { port, shared })
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// Changes the link's behaviour from now on (a cut closes what is open).
    pub fn set(&self, fault: LinkFault) {
        if fault.cut {
            self.shared.generation.fetch_add(1, Ordering::SeqCst);
        }
        if let Ok(mut f) = self.shared.fault.lock() {
            *f = fault;
        }
    }

    pub fn fault(&self) -> LinkFault {
        self.shared.fault()
    }

    pub fn stats(&self) -> RelayStats {
        self.shared
            .stats
            .lock()
            .map(|s| s.clone())
            .unwrap_or_default()
    }
}

impl Drop for TcpRelay {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.shared.generation.fetch_add(1, Ordering::SeqCst);
    }
}

fn accept_loop(listener: TcpListener, upstream: SocketAddr, s: Arc<Shared>) {
    while !s.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((client, _)) => {
                if s.fault().cut {
                    s.count(|st| st.refused += 1);
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                }
                let Ok(up) = TcpStream::connect_timeout(&upstream, Duration::from_secs(2)) else {
                    let _ = client.shutdown(Shutdown::Both);
                    continue;
                };
                s.count(|st| st.connections += 1);
                let _ = client.set_nonblocking(false);
                let _ = client.set_nodelay(true);
                let _ = up.set_nodelay(true);
                let generation = s.generation.load(Ordering::SeqCst);
                let conn = Arc::new(Conn {
                    a: client,
                    b: up,
                    a_closed: AtomicBool::new(false),
                    b_closed: AtomicBool::new(false),
                    generation,
                });
                for dir in [Dir::AtoB, Dir::BtoA] {
                    let (c, s2) = (conn.clone(), s.clone());
                    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
                    let (c2, s3) = (conn.clone(), s.clone());
                    let _ = std::thread::Builder::new()
                        .name("tcp-relay-read".into())
                        .spawn(move || read_side(&c, dir, &s2, tx));
                    let _ = std::thread::Builder::new()
                        .name("tcp-relay-write".into())
                        .spawn(move || write_side(&c2, dir, &s3, rx));
                }
                let (c, s2) = (conn.clone(), s.clone());
                let _ = std::thread::Builder::new()
                    .name("tcp-relay-watch".into())
                    .spawn(move || watch(&c, &s2));
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(10));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// One relayed connection: `a` the client's side, `b` the upstream's.
struct Conn {
    a: TcpStream,
    b: TcpStream,
    a_closed: AtomicBool,
    b_closed: AtomicBool,
    generation: u64,
}

impl Conn {
    fn close_both(&self) {
        let _ = self.a.shutdown(Shutdown::Both);
        let _ = self.b.shutdown(Shutdown::Both);
        self.a_closed.store(true, Ordering::SeqCst);
        self.b_closed.store(true, Ordering::SeqCst);
    }
    fn done(&self) -> bool {
        self.a_closed.load(Ordering::SeqCst) && self.b_closed.load(Ordering::SeqCst)
    }
}

#[derive(Debug, Clone, Copy)]
enum Dir {
    AtoB,
    BtoA,
}

/// Closes the connection when a cut comes, and, when one end has gone, the other end too
/// once the link passes traffic (in a partition its close would not get through either).
fn watch(c: &Conn, s: &Shared) {
    loop {
        std::thread::sleep(Duration::from_millis(10));
        if c.done() {
            return;
        }
        if s.stop.load(Ordering::SeqCst) || s.generation.load(Ordering::SeqCst) != c.generation {
            s.count(|st| st.closed_by_cut += 1);
            c.close_both();
            return;
        }
        let one_gone = c.a_closed.load(Ordering::SeqCst) || c.b_closed.load(Ordering::SeqCst);
        if one_gone && !s.fault().blackhole {
            c.close_both();
            return;
        }
    }
}

fn read_side(c: &Conn, dir: Dir, s: &Shared, tx: mpsc::Sender<(Instant, Vec<u8>)>) {
    let (mut from, closed) = match dir {
        Dir::AtoB => (&c.a, &c.a_closed),
        Dir::BtoA => (&c.b, &c.b_closed),
    };
    let mut buf = vec![0u8; 16 * 1024];
    let mut last_release = Instant::now();
    loop {
        match from.read(&mut buf) {
            Ok(0) | Err(_) => {
                closed.store(true, Ordering::SeqCst);
                return;
            }
            Ok(n) => {
                let f = s.fault();
                let now = Instant::now();
                let mut at = now + f.delay;
                if !f.jitter.is_zero()
                    && let Ok(mut rng) = s.rng.lock()
                {
                    let j = f.jitter.as_secs_f64();
                    let d = (f.delay.as_secs_f64() + rng.random_range(-j..=j)).max(0.0);
                    at = now + Duration::from_secs_f64(d);
                }
                let mut lost = false;
                if f.loss > 0.0
                    && let Ok(mut rng) = s.rng.lock()
                {
                    let mut rto = f.rto.max(Duration::from_millis(1));
                    while rng.random_bool(f.loss.clamp(0.0, 0.95)) {
                        lost = true;
                        at += rto;
                        rto = (rto * 2).min(Duration::from_secs(5));
                    }
                }
                if f.rate_bps > 0 {
                    let tx_time = Duration::from_secs_f64(n as f64 / f.rate_bps as f64);
                    at = at.max(last_release + tx_time);
                }
                // In order, as TCP delivers.
                at = at.max(last_release);
                last_release = at;
                s.count(|st| {
                    st.chunks += 1;
                    st.bytes += n as u64;
                    if lost {
                        st.lost_chunks += 1;
                    }
                });
                if tx.send((at, buf[..n].to_vec())).is_err() {
                    return;
                }
            }
        }
    }
}

fn write_side(c: &Conn, dir: Dir, s: &Shared, rx: mpsc::Receiver<(Instant, Vec<u8>)>) {
    let (mut to, src_closed, dst_closed) = match dir {
        Dir::AtoB => (&c.b, &c.a_closed, &c.b_closed),
        Dir::BtoA => (&c.a, &c.b_closed, &c.a_closed),
    };
    loop {
        let (at, data) = match rx.recv_timeout(Duration::from_millis(50)) {
            Ok(x) => x,
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if c.done() {
                    return;
                }
                continue;
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => return,
        };
        // Wait for the release time and for the link to pass traffic.
        loop {
            if c.done() || dst_closed.load(Ordering::SeqCst) {
                return;
            }
            let f = s.fault();
            if f.blackhole {
                // A sender that gave up during the partition: its data never arrives.
                if src_closed.load(Ordering::SeqCst) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(10));
                continue;
            }
            let now = Instant::now();
            if now >= at {
                break;
            }
            std::thread::sleep((at - now).min(Duration::from_millis(10)));
        }
        if to.write_all(&data).is_err() {
            dst_closed.store(true, Ordering::SeqCst);
            return;
        }
    }
}

/// A UDP relay for one MAVLink link: binds `listen` (where the flight controller sends),
/// forwards to the agent at `agent`, and sends the agent's datagrams back to whoever sent
/// from the flight controller's side last.
pub struct UdpRelay {
    shared: Arc<UdpShared>,
}

struct UdpShared {
    /// Share of datagrams dropped (1.0 = the link is cut).
    drop: Mutex<f64>,
    stop: AtomicBool,
    dropped: AtomicU64,
    passed: AtomicU64,
}

impl UdpRelay {
    pub fn start(listen: SocketAddr, agent: SocketAddr, seed: u64) -> std::io::Result<UdpRelay> {
        let sock = UdpSocket::bind(listen)?;
        sock.set_read_timeout(Some(Duration::from_millis(50)))?;
        let shared = Arc::new(UdpShared {
            drop: Mutex::new(0.0),
            stop: AtomicBool::new(false),
            dropped: AtomicU64::new(0),
            passed: AtomicU64::new(0),
        });
        let s = shared.clone();
        std::thread::Builder::new()
            .name(format!("udp-relay-{}", listen.port()))
            .spawn(move || {
                let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
                let mut fc: Option<SocketAddr> = None;
                let mut buf = vec![0u8; 65536];
                while !s.stop.load(Ordering::SeqCst) {
                    let Ok((n, from)) = sock.recv_from(&mut buf) else {
                        continue;
                    };
                    let to = if from == agent {
                        match fc {
                            Some(a) => a,
                            None => continue,
                        }
                    } else {
                        fc = Some(from);
                        agent
                    };
                    let p = s.drop.lock().map(|d| *d).unwrap_or(0.0);
                    if p >= 1.0 || (p > 0.0 && rng.random_bool(p.clamp(0.0, 1.0))) {
                        s.dropped.fetch_add(1, Ordering::Relaxed);
                        continue;
                    }
                    s.passed.fetch_add(1, Ordering::Relaxed);
                    let _ = sock.send_to(&buf[..n], to);
                }
            })?;
        Ok(UdpRelay { shared })
    }

    /// Drops this share of datagrams from now on (1.0 cuts the link, 0.0 restores it).
    pub fn set_drop(&self, share: f64) {
        if let Ok(mut d) = self.shared.drop.lock() {
            *d = share;
        }
    }

    /// (passed, dropped) datagrams so far.
    pub fn counts(&self) -> (u64, u64) {
        (
            self.shared.passed.load(Ordering::Relaxed),
            self.shared.dropped.load(Ordering::Relaxed),
        )
    }
}

impl Drop for UdpRelay {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn echo_server() -> SocketAddr {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap();
        std::thread::spawn(move || {
            for s in l.incoming() {
                let Ok(mut s) = s else { continue };
                std::thread::spawn(move || {
                    let mut buf = [0u8; 1024];
                    while let Ok(n) = s.read(&mut buf) {
                        if n == 0 || s.write_all(&buf[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    fn roundtrip(c: &mut TcpStream, msg: &[u8]) -> Option<Duration> {
        let t = Instant::now();
        c.write_all(msg).ok()?;
        let mut got = vec![0u8; msg.len()];
        c.read_exact(&mut got).ok()?;
        assert_eq!(got, msg);
        Some(t.elapsed())
    }

    #[test]
    fn relays_delays_blackholes_and_cuts() {
        let relay = TcpRelay::start(echo_server(), 1).unwrap();
        let mut c = TcpStream::connect(("127.0.0.1", relay.port())).unwrap();
        c.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        assert!(roundtrip(&mut c, b"hello").unwrap() < Duration::from_millis(200));

        relay.set(LinkFault {
            delay: Duration::from_millis(100),
            ..LinkFault::default()
        });
        let rt = roundtrip(&mut c, b"slow").unwrap();
        assert!(rt >= Duration::from_millis(200), "{rt:?}");

        // A partition holds the data; healing delivers it.
        relay.set(LinkFault {
            blackhole: true,
            ..LinkFault::default()
        });
        c.write_all(b"held").unwrap();
        c.set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let mut buf = [0u8; 4];
        assert!(
            c.read_exact(&mut buf).is_err(),
            "nothing passes a partition"
        );
        relay.set(LinkFault::default());
        c.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        c.read_exact(&mut buf).unwrap();
        assert_eq!(&buf, b"held");

        // A cut closes the connection and refuses new ones until it is lifted.
        relay.set(LinkFault {
            cut: true,
            ..LinkFault::default()
        });
        std::thread::sleep(Duration::from_millis(100));
        assert!(roundtrip(&mut c, b"gone").is_none());
        let mut c2 = TcpStream::connect(("127.0.0.1", relay.port())).unwrap();
        c2.set_read_timeout(Some(Duration::from_millis(500)))
            .unwrap();
        assert!(roundtrip(&mut c2, b"refused").is_none());
        relay.set(LinkFault::default());
        let mut c3 = TcpStream::connect(("127.0.0.1", relay.port())).unwrap();
        c3.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
        assert!(roundtrip(&mut c3, b"back").is_some());
        let st = relay.stats();
        assert!(st.refused >= 1 && st.closed_by_cut >= 1, "{st:?}");
    }

    #[test]
    fn udp_relay_forwards_both_ways_and_cuts() {
        let fc = UdpSocket::bind("127.0.0.1:0").unwrap();
        let agent = UdpSocket::bind("127.0.0.1:0").unwrap();
        for s in [&fc, &agent] {
            s.set_read_timeout(Some(Duration::from_millis(500)))
                .unwrap();
        }
        let listen = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap();
        let relay = UdpRelay::start(listen, agent.local_addr().unwrap(), 1).unwrap();
        let mut buf = [0u8; 16];
        fc.send_to(b"hb", listen).unwrap();
        let (n, from) = agent.recv_from(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"hb");
        agent.send_to(b"cmd", from).unwrap();
        let (n, _) = fc.recv_from(&mut buf).unwrap();
        assert_eq!(&buf[..n], b"cmd");
        relay.set_drop(1.0);
        fc.send_to(b"hb", listen).unwrap();
        assert!(agent.recv_from(&mut buf).is_err());
        assert_eq!(relay.counts(), (2, 1));
    }
}
