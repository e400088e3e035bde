//! Socket shell: runs a [`Swarm`] on its own thread in real time × `speedup`, with each
//! vehicle on its own endpoints (PX4: UDP; ArduPilot: TCP server). The thread polls
//! non-blocking sockets every millisecond, feeds decoded frames to the cores, advances the
//! virtual clock from a monotonic clock, and writes whatever the cores emit.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use cairn_proto::MissionTime;
use serde::Serialize;

use crate::SimError;
use crate::autopilot::{AutopilotStats, VehicleTruth};
use crate::codec::{DecodeStats, FrameDecoder};
use crate::config::{Flavour, SimConfig};
use crate::signing::timestamp_from_unix_us;
use crate::swarm::Swarm;

/// How a client reaches one vehicle.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct VehicleEndpoint {
    pub index: usize,
    pub system_id: u8,
    pub flavour: Flavour,
    /// PX4: the sim's own UDP port (clients may also send here, `udpout`).
    pub udp_local: Option<SocketAddr>,
    /// PX4: where the sim sends until a client talks to it (the client listens here).
    pub udp_remote: Option<SocketAddr>,
    /// PX4: the GCS link's own port and its destination (14550).
    pub gcs_local: Option<SocketAddr>,
    pub gcs_remote: Option<SocketAddr>,
    /// ArduPilot: the TCP server address.
    pub tcp: Option<SocketAddr>,
    /// Connection string for MAVSDK / pymavlink style clients, e.g. `udpin://127.0.0.1:14540`
    /// or `tcp://127.0.0.1:5760`.
    pub client_url: String,
}

/// Per-vehicle link counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    pub decode: DecodeStats,
    pub autopilot: AutopilotStats,
    pub bytes_in: u64,
    pub bytes_out: u64,
    pub frames_out: u64,
    pub send_errors: u64,
    pub tcp_clients: usize,
    /// Bytes read and discarded, and frames not sent, while the link was cut.
    pub bytes_dropped_in: u64,
    pub frames_dropped_out: u64,
}

struct UdpLink {
    sock: UdpSocket,
    remote: SocketAddr,
}

struct TcpClient {
    stream: TcpStream,
    decoder: FrameDecoder,
    out: Vec<u8>,
}

struct VehicleLinks {
    udp: Vec<UdpLink>,
    listener: Option<TcpListener>,
    clients: Vec<TcpClient>,
    decoder: FrameDecoder,
    seq: u8,
    stats: LinkStats,
}

struct Shared {
    swarm: Mutex<Swarm>,
    stats: Mutex<Vec<LinkStats>>,
    stop: AtomicBool,
    /// Per vehicle: the radio/serial link is cut (fault injection, [`SimHandle::cut_link`]).
    cut: Vec<AtomicBool>,
}

/// A running simulation. Dropping it shuts the thread down.
pub struct SimHandle {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
    endpoints: Vec<VehicleEndpoint>,
    speedup: f64,
}

fn bind_udp(addr: SocketAddr, what: &'static str) -> Result<UdpSocket, SimError> {
    let s = UdpSocket::bind(addr).map_err(|source| SimError::Bind { what, addr, source })?;
    s.set_nonblocking(true)?;
    Ok(s)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic elsewhere must not take the sim down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Opens every endpoint of `config` and starts the simulation thread.
pub fn spawn(config: SimConfig) -> Result<SimHandle, SimError> {
    let mut swarm = Swarm::new(config.clone())?;
    let keys = config.signing.load_keys(config.vehicles)?;
    for (i, key) in keys.into_iter().enumerate() {
        if let Some(v) = swarm.vehicle_mut(i) {
            v.set_signing_key(key);
        }
    }
    let p = &config.ports;
    let o = p.port_offset;
    let mut links = Vec::new();
    let mut endpoints = Vec::new();
    for i in 0..config.vehicles {
        let idx = i as u16;
        let flavour = config.flavour_of(i);
        let sysid = swarm.vehicle(i).map(|v| v.system_id()).unwrap_or(0);
        let mut ep = VehicleEndpoint {
            index: i,
            system_id: sysid,
            flavour,
            udp_local: None,
            udp_remote: None,
            gcs_local: None,
            gcs_remote: None,
            tcp: None,
            client_url: String::new(),
        };
        let mut vl = VehicleLinks {
            udp: Vec::new(),
            listener: None,
            clients: Vec::new(),
            decoder: FrameDecoder::new(),
            seq: 0,
            stats: LinkStats::default(),
        };
        match flavour {
            Flavour::Px4 => {
                let local = SocketAddr::new(p.bind, p.px4_local_base + idx + o);
                let remote_ip = config.remote_of(i);
                let remote = SocketAddr::new(remote_ip, p.px4_remote_base + idx + o);
                vl.udp.push(UdpLink {
                    sock: bind_udp(local, "PX4 offboard UDP link")?,
                    remote,
                });
                ep.udp_local = Some(local);
                ep.udp_remote = Some(remote);
                ep.client_url = format!("udpin://{remote_ip}:{}", remote.port());
                if p.px4_gcs_link {
                    let gl = SocketAddr::new(p.bind, p.px4_gcs_local_base + idx + o);
                    let gr = SocketAddr::new(remote_ip, p.px4_gcs_remote_port + o);
                    vl.udp.push(UdpLink {
                        sock: bind_udp(gl, "PX4 GCS UDP link")?,
                        remote: gr,
                    });
                    ep.gcs_local = Some(gl);
                    ep.gcs_remote = Some(gr);
                }
            }
            Flavour::ArduPilot => {
                let addr = SocketAddr::new(
                    p.bind,
                    p.ardupilot_tcp_base + p.ardupilot_tcp_stride * idx + o,
                );
                let l = TcpListener::bind(addr).map_err(|source| SimError::Bind {
                    what: "ArduPilot TCP server",
                    addr,
                    source,
                })?;
                l.set_nonblocking(true)?;
                vl.listener = Some(l);
                ep.tcp = Some(addr);
                ep.client_url = format!("tcp://{addr}");
            }
        }
        links.push(vl);
        endpoints.push(ep);
    }
    let shared = Arc::new(Shared {
        swarm: Mutex::new(swarm),
        stats: Mutex::new(vec![LinkStats::default(); config.vehicles]),
        stop: AtomicBool::new(false),
        cut: (0..config.vehicles)
            .map(|_| AtomicBool::new(false))
            .collect(),
    });
    let epoch_us = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0);
    {
        let mut s = lock(&shared.swarm);
        for v in s.vehicles_mut() {
            v.set_unix_epoch_us(epoch_us);
        }
    }
    let sh = shared.clone();
    let speedup = config.speedup;
    let thread = std::thread::Builder::new()
        .name("cairn-sim".into())
        .spawn(move || run_loop(sh, links, speedup))
        .map_err(|e| SimError::Thread(e.to_string()))?;
    tracing::info!(vehicles = config.vehicles, speedup, "simulation started");
    Ok(SimHandle {
        shared,
        thread: Some(thread),
        endpoints,
        speedup,
    })
}

/// The signing timestamp now (wall clock).
fn signing_now() -> u64 {
    timestamp_from_unix_us(
        SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_micros() as u64)
            .unwrap_or(0),
    )
}

fn run_loop(shared: Arc<Shared>, mut links: Vec<VehicleLinks>, speedup: f64) {
    let start = Instant::now();
    let mut buf = vec![0u8; 65536];
    let mut out = Vec::with_capacity(4096);
    let mut last_stats = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let virt =
            MissionTime::from_millis((start.elapsed().as_secs_f64() * speedup * 1000.0) as u64);
        {
            let mut swarm = lock(&shared.swarm);
            swarm.advance_to(virt);
            for (i, vl) in links.iter_mut().enumerate() {
                let cut = shared.cut.get(i).is_some_and(|c| c.load(Ordering::Relaxed));
                receive(i, vl, &mut swarm, &mut buf, virt, cut);
            }
            for (i, vl) in links.iter_mut().enumerate() {
                let cut = shared.cut.get(i).is_some_and(|c| c.load(Ordering::Relaxed));
                let Some(v) = swarm.vehicle_mut(i) else {
                    continue;
                };
                out.clear();
                while let Some(m) = v.poll_transmit() {
                    if cut {
                        vl.stats.frames_dropped_out += 1;
                        continue;
                    }
                    v.encode(&mut out, vl.seq, &m, signing_now());
                    vl.seq = vl.seq.wrapping_add(1);
                    vl.stats.frames_out += 1;
                    // One frame per datagram, as PX4 and ArduPilot send.
                    transmit_udp(vl, &out);
                    transmit_tcp(vl, &out);
                    out.clear();
                }
                vl.stats.autopilot = v.stats;
            }
        }
        if last_stats.elapsed() >= Duration::from_millis(100) {
            let mut st = lock(&shared.stats);
            for (i, vl) in links.iter().enumerate() {
                if let Some(s) = st.get_mut(i) {
                    *s = vl.stats;
                }
            }
            last_stats = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    tracing::info!("simulation stopped");
}

/// Reads every socket of vehicle `i`; while `cut`, what arrives is read and dropped (a cut
/// radio loses frames, it does not queue them), and TCP connections stay open.
fn receive(
    i: usize,
    vl: &mut VehicleLinks,
    swarm: &mut Swarm,
    buf: &mut [u8],
    now: MissionTime,
    cut: bool,
) {
    let Some(v) = swarm.vehicle_mut(i) else {
        return;
    };
    for link in &mut vl.udp {
        loop {
            match link.sock.recv_from(buf) {
                Ok((n, from)) => {
                    if cut {
                        vl.stats.bytes_dropped_in += n as u64;
                        continue;
                    }
                    vl.stats.bytes_in += n as u64;
                    let ts = signing_now();
                    let mut accepted = false;
                    for f in vl.decoder.push_datagram_frames(&buf[..n]) {
                        accepted |= v.handle_frame(&f, now, ts);
                    }
                    // PX4 answers whoever talked to it last; with signing on, only a
                    // sender whose frames passed the checks (an unsigned injector cannot
                    // take the link over).
                    if accepted || !v.signing() {
                        link.remote = from;
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                // ICMP port-unreachable from an earlier send, or similar: keep going.
                Err(_) => break,
            }
        }
    }
    if let Some(l) = &vl.listener {
        while let Ok((s, from)) = l.accept() {
            if s.set_nonblocking(true).is_ok() {
                let _ = s.set_nodelay(true);
                tracing::info!(%from, sysid = v.system_id(), "TCP client connected");
                vl.clients.push(TcpClient {
                    stream: s,
                    decoder: FrameDecoder::new(),
                    out: Vec::new(),
                });
            }
        }
    }
    let mut closed = Vec::new();
    for (k, c) in vl.clients.iter_mut().enumerate() {
        loop {
            match c.stream.read(buf) {
                Ok(0) => {
                    closed.push(k);
                    break;
                }
                Ok(n) if cut => vl.stats.bytes_dropped_in += n as u64,
                Ok(n) => {
                    vl.stats.bytes_in += n as u64;
                    let ts = signing_now();
                    for f in c.decoder.push_frames(&buf[..n]) {
                        v.handle_frame(&f, now, ts);
                    }
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => {
                    closed.push(k);
                    break;
                }
            }
        }
    }
    let mut agg = vl.decoder.stats;
    for c in &vl.clients {
        agg.frames += c.decoder.stats.frames;
        agg.bad_crc += c.decoder.stats.bad_crc;
        agg.unknown_id += c.decoder.stats.unknown_id;
        agg.malformed += c.decoder.stats.malformed;
        agg.garbage_bytes += c.decoder.stats.garbage_bytes;
    }
    vl.stats.decode = agg;
    for k in closed.into_iter().rev() {
        vl.clients.swap_remove(k);
    }
    vl.stats.tcp_clients = vl.clients.len();
}

fn transmit_udp(vl: &mut VehicleLinks, frame: &[u8]) {
    for link in &vl.udp {
        match link.sock.send_to(frame, link.remote) {
            Ok(n) => vl.stats.bytes_out += n as u64,
            Err(_) => vl.stats.send_errors += 1,
        }
    }
}

fn transmit_tcp(vl: &mut VehicleLinks, frame: &[u8]) {
    let mut dead = Vec::new();
    for (k, c) in vl.clients.iter_mut().enumerate() {
        c.out.extend_from_slice(frame);
        while !c.out.is_empty() {
            match c.stream.write(&c.out) {
                Ok(0) => {
                    dead.push(k);
                    break;
                }
                Ok(n) => {
                    vl.stats.bytes_out += n as u64;
                    c.out.drain(..n);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(_) => {
                    dead.push(k);
                    break;
                }
            }
        }
        // A client that stops reading is dropped rather than buffering without bound.
        if c.out.len() > 4 * 1024 * 1024 {
            dead.push(k);
        }
    }
    dead.sort_unstable();
    dead.dedup();
    for k in dead.into_iter().rev() {
        vl.clients.swap_remove(k);
    }
}

impl SimHandle {
    pub fn endpoints(&self) -> &[VehicleEndpoint] {
        &self.endpoints
    }

    pub fn speedup(&self) -> f64 {
        self.speedup
    }

    /// Ground truth of vehicle `i`.
    pub fn truth(&self, i: usize) -> Option<VehicleTruth> {
        lock(&self.shared.swarm).truth(i)
    }

    pub fn truths(&self) -> Vec<VehicleTruth> {
        lock(&self.shared.swarm).truths()
    }

    /// Current virtual time.
    pub fn now(&self) -> MissionTime {
        lock(&self.shared.swarm).now()
    }

    /// Link counters per vehicle (refreshed every 100 ms).
    pub fn link_stats(&self) -> Vec<LinkStats> {
        lock(&self.shared.stats).clone()
    }

    /// Runs `f` on the swarm under the lock (fault injection: wind, GPS outage, params).
    pub fn with_swarm<R>(&self, f: impl FnOnce(&mut Swarm) -> R) -> R {
        f(&mut lock(&self.shared.swarm))
    }

    /// Cuts (`true`) or restores vehicle `i`'s MAVLink link: while cut, nothing it sends
    /// leaves and nothing sent to it arrives, as when a radio or serial cable fails. The
    /// vehicle itself flies on under its own failsafes. Returns false for an unknown index.
    pub fn cut_link(&self, i: usize, cut: bool) -> bool {
        match self.shared.cut.get(i) {
            Some(c) => {
                c.store(cut, Ordering::Relaxed);
                tracing::info!(vehicle = i, cut, "MAVLink link fault injection");
                true
            }
            None => false,
        }
    }

    /// Whether the simulation thread is still running.
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    /// Stops the thread and closes every socket.
    pub fn shutdown(mut self) {
        self.stop_and_join();
    }

    fn stop_and_join(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("simulation thread panicked");
        }
    }
}

impl Drop for SimHandle {
    fn drop(&mut self) {
        self.stop_and_join();
    }
}
